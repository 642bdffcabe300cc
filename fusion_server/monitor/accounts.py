"""Named monitor accounts: a users file of (name, role, argon2id hash), and ``dps monitor user add|list|remove``.

The file (JSON, written atomically with mode 0600) lives next to the monitor config unless ``users_file`` says
otherwise::

    {"version": 1, "users": {"alice": {"role": "operator", "hash": "$argon2id$v=19$m=65536,t=3,p=4$...",
                                       "created_t": 1766380000.0}}}

Passwords are hashed with argon2id (memory-hard; ``argon2-cffi``'s RFC 9106 parameters: 64 MiB, 3 passes,
4 lanes). A name that is not in the file still costs one verification (a fixed dummy hash), so the answer time
does not tell which names exist. The monitor re-reads the file when it changes: a user added while it runs can
log in at once, a removed one cannot log in again (sessions already open last until they expire or log out).
"""

from __future__ import annotations

import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Any

ROLES = ("operator", "viewer")
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.@-]{0,63}$")
MIN_PASSWORD = 10
DEFAULT_USERS_FILE = "monitor_users.json"


def _hasher() -> Any:
    from argon2 import PasswordHasher  # argon2-cffi; defaults: argon2id, RFC 9106 low-memory profile

    return PasswordHasher()


def users_path(config_path: str | Path | None, users_file: str | None) -> Path | None:
    """Where the users file is: ``users_file`` (relative to the config's directory), else
    ``<config dir>/monitor_users.json``; None without either."""
    base = Path(config_path).resolve().parent if config_path else Path.cwd()
    if users_file:
        p = Path(users_file).expanduser()
        return p if p.is_absolute() else base / p
    return base / DEFAULT_USERS_FILE if config_path else None


class UserStore:
    """The users file, re-read when its modification time changes."""

    def __init__(self, path: str | Path | None) -> None:
        self.path = Path(path) if path else None
        self.users: dict[str, dict] = {}
        self._stamp: tuple | None = None
        self._ph = None
        self._dummy: str | None = None
        self.reload()

    @property
    def ph(self) -> Any:
        if self._ph is None:
            self._ph = _hasher()
        return self._ph

    def reload(self) -> None:
        if self.path is None:
            return
        try:
            st = self.path.stat()
        except FileNotFoundError:
            self.users, self._stamp = {}, None
            return
        stamp = (st.st_mtime_ns, st.st_size, st.st_ino)
        if stamp == self._stamp:
            return
        doc = json.loads(self.path.read_text(encoding="utf-8"))
        users = doc.get("users") if isinstance(doc, dict) else None
        if not isinstance(users, dict):
            raise ValueError(f"{self.path}: 'users' must be a mapping")
        self.users = {n: u for n, u in users.items()
                      if isinstance(u, dict) and u.get("role") in ROLES and isinstance(u.get("hash"), str)}
        self._stamp = stamp

    def save(self) -> None:
        assert self.path is not None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + f".tmp{os.getpid()}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump({"version": 1, "users": self.users}, fh, indent=1, sort_keys=True)
            fh.write("\n")
        os.chmod(tmp, 0o600)
        os.replace(tmp, self.path)
        self._stamp = None
        self.reload()

    def add(self, name: str, password: str, role: str) -> None:
        if not NAME_RE.match(name):
            raise ValueError(f"name {name!r}: letters, digits and _ . @ - only (at most 64)")
        if role not in ROLES:
            raise ValueError(f"role {role!r}: one of {', '.join(ROLES)}")
        if len(password) < MIN_PASSWORD:
            raise ValueError(f"password: at least {MIN_PASSWORD} characters")
        self.reload()
        self.users[name] = {"role": role, "hash": self.ph.hash(password), "created_t": time.time()}
        self.save()

    def remove(self, name: str) -> bool:
        self.reload()
        if self.users.pop(name, None) is None:
            return False
        self.save()
        return True

    def verify(self, name: str, password: str) -> str | None:
        """The role of ``name`` if ``password`` is its password, else None (slow on purpose: argon2id)."""
        from argon2.exceptions import InvalidHashError, VerificationError

        try:
            self.reload()
        except (OSError, ValueError):
            pass  # keep the last good copy
        user = self.users.get(name)
        if user is None:
            if self._dummy is None:
                self._dummy = self.ph.hash("not a password of anyone")
            try:
                self.ph.verify(self._dummy, password)
            except (VerificationError, InvalidHashError):
                pass
            return None
        try:
            self.ph.verify(user["hash"], password)
        except (VerificationError, InvalidHashError):
            return None
        return user["role"]


# ------------------------------------------------------------------------------------------ dps monitor user
def _read_password(confirm: bool = True) -> str:
    if sys.stdin.isatty():
        import getpass

        pw = getpass.getpass("password: ")
        if confirm and getpass.getpass("again: ") != pw:
            raise ValueError("the two passwords differ")
        return pw
    return sys.stdin.readline().rstrip("\r\n")


def user_command(args: Any) -> int:
    users_file = None
    if args.user_config and not args.users:
        from common.config import ConfigError, read_mapping

        try:
            users_file = (read_mapping(args.user_config) or {}).get("users_file")
        except ConfigError as e:
            print(f"dps monitor user: {e}", file=sys.stderr)
            return 2
    path = Path(args.users) if args.users else users_path(args.user_config, users_file)
    if path is None:
        print("dps monitor user: give --config (the monitor config) or --users FILE", file=sys.stderr)
        return 2
    try:
        store = UserStore(path)
        if args.user_cmd == "add":
            store.add(args.name, _read_password(), args.role)
            print(f"{args.name}: {args.role} in {path}")
        elif args.user_cmd == "remove":
            if not store.remove(args.name):
                print(f"dps monitor user: no user {args.name!r} in {path}", file=sys.stderr)
                return 1
            print(f"{args.name}: removed from {path}")
        else:
            for name, u in sorted(store.users.items()):
                print(f"{name}\t{u['role']}")
    except (OSError, ValueError) as e:
        print(f"dps monitor user: {e}", file=sys.stderr)
        return 2
    return 0
