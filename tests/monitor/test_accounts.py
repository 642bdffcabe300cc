"""Named operators against a real monitor process on a real router (issue 20, item 5): the users file made by
``dps monitor user add`` (argon2id, mode 0600), login and session cookie, CSRF on every state-changing request,
viewers cannot command, login rate limit, and the audit log (on disk and on the operators' page)."""

from __future__ import annotations

import json
import stat
import subprocess
import time
from pathlib import Path

import pytest

from common.messages import RobotReply
from tests.monitor.conftest import OPERATOR, ROOT, SITE, USERS, Client, add_user, wait_until

# a short window so the rate-limit test (last in the module) does not lock the other tests out for long
MONITOR_EXTRA = {"login_max_failures": 4, "login_window_s": 4.0}


def users_file(monitor) -> Path:
    return Path(monitor.command_log).parent / "monitor_users.json"


def audit_lines(monitor) -> list[dict]:
    if not monitor.command_log.exists():
        return []
    return [json.loads(line) for line in monitor.command_log.read_text().splitlines()]


def test_users_file_holds_argon2id_hashes_readable_by_the_owner_only(monitor):
    path = users_file(monitor)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    doc = json.loads(path.read_text())
    assert {n: u["role"] for n, u in doc["users"].items()} == {n: r for n, (r, _) in USERS.items()}
    for name, (_, password) in USERS.items():
        h = doc["users"][name]["hash"]
        assert h.startswith("$argon2id$") and "m=65536" in h and password not in path.read_text()
    from argon2 import PasswordHasher  # the peer library verifies what the command wrote

    assert PasswordHasher().verify(doc["users"]["alice"]["hash"], USERS["alice"][1])


def test_user_command_refuses_bad_input(tmp_path):
    def run(*args: str, password: str = "long-enough-pw") -> subprocess.CompletedProcess:
        return subprocess.run([str(ROOT / ".venv/bin/python"), "-m", "common.cli", "monitor", "user", *args],
                              input=password + "\n", text=True, capture_output=True, cwd=ROOT, timeout=60)

    f = str(tmp_path / "u.json")
    r = run("add", "bob", "--role", "operator", "--users", f, password="short")
    assert r.returncode == 2 and "password" in r.stderr
    r = run("add", "bob<script>", "--role", "viewer", "--users", f)
    assert r.returncode == 2 and "name" in r.stderr
    assert run("add", "bob", "--role", "admin", "--users", f).returncode == 2  # argparse: no such role
    assert run("add", "bob", "--role", "viewer", "--users", f).returncode == 0
    assert run("list", "--users", f).stdout == "bob\tviewer\n"
    assert run("remove", "bob", "--users", f).returncode == 0 and run("list", "--users", f).stdout == ""
    assert run("remove", "bob", "--users", f).returncode == 1


def test_login_sets_a_strict_http_only_session_cookie(monitor):
    c = Client(monitor.url)
    status, body = c.login("alice", "wrong-password-1")
    assert status == 401 and not list(c.jar)
    status, body = c.login("alice")
    assert status == 200 and body["role"] == "operator" and body["name"] == "alice" and len(body["csrf"]) >= 32
    cookie = next(h for h in c.last_set_cookie if h.startswith("dps_session="))
    attrs = {a.strip().lower() for a in cookie.split(";")[1:]}
    assert "httponly" in attrs and "samesite=strict" in attrs and "path=/" in attrs
    assert "secure" not in attrs  # plain HTTP here; over HTTPS the cookie is Secure (test_tls.py)
    assert c.request("GET", "/api/whoami")[1] == {"role": "operator", "name": "alice", "via": "password",
                                                  "csrf": body["csrf"], "may_view": True}
    v = Client(monitor.url)
    assert v.login("victor")[1]["role"] == "viewer"
    assert Client(monitor.url).login("nobody", "whatever-pass")[0] == 401


def test_command_refused_without_session_with_wrong_csrf_or_from_a_viewer(monitor, cmd_watcher):
    anon, op, viewer = Client(monitor.url), Client(monitor.url), Client(monitor.url)
    op.login("alice")
    viewer.login("victor")
    n0 = len(audit_lines(monitor))
    cases = [
        (anon.command("stop"), "log in"),
        (op.command("stop", csrf=False), "X-CSRF-Token"),                        # no CSRF token
        (op.command("stop", headers={"X-CSRF-Token": "x" * 43}), "X-CSRF-Token"),  # a wrong one
        (op.command("stop", headers={"X-CSRF-Token": viewer.csrf}), "X-CSRF-Token"),  # another session's
        (viewer.command("stop"), "viewer"),                                     # a viewer, with its own CSRF
    ]
    for (status, body), word in cases:
        assert status == 403 and word in body["detail"], (status, body)
    status, sent = op.command("stop")  # barrier: the operator's command after the refused ones
    assert status == 200 and sent["operator"] == "alice"
    wait_until(lambda: cmd_watcher.messages(), 10, "the operator's command on the bus")
    assert [m.request_id for m in cmd_watcher.messages()] == [sent["request_id"]]  # nothing else reached the bus
    lines = audit_lines(monitor)[n0:]
    assert [(r["result"], r.get("refused"), r.get("operator")) for r in lines] == [
        ("refused", "not logged in", None), ("refused", "csrf", "alice"), ("refused", "csrf", "alice"),
        ("refused", "csrf", "alice"), ("refused", "viewer", "victor"), ("sent", None, "alice")]
    # logout (itself CSRF-checked) ends the session
    assert op.request("POST", "/api/logout", {}, csrf=False)[0] == 403
    assert op.request("POST", "/api/logout", {})[0] == 200
    assert op.command("stop")[0] == 403 and op.request("GET", "/api/whoami")[1]["role"] == "viewer"


def test_audit_log_records_command_and_result(monitor, cmd_watcher):
    op = Client(monitor.url)
    op.login("alice")
    status, sent = op.command("goto_point", {"x_m": 2.0, "y_m": 1.5})
    assert status == 200
    rid = sent["request_id"]
    wait_until(lambda: cmd_watcher.messages(), 10, "the command on the bus")
    cmd_watcher.put(f"dps/{SITE}/robot/robot/reply", RobotReply(request_id=rid, t=time.time(), state="done",
                                                                  detail="arrived"))
    wait_until(lambda: any(r.get("request_id") == rid and r["result"] == "done" for r in audit_lines(monitor)),
               10, "the robot's result in the audit log")
    mine = [r for r in audit_lines(monitor) if r.get("request_id") == rid]
    assert [r["result"] for r in mine] == ["sent", "done"]
    first = mine[0]
    assert first["operator"] == "alice" and first["role"] == "operator" and first["client"] == "127.0.0.1"
    assert first["action"] == "goto_point" and first["args"] == {"x_m": 2.0, "y_m": 1.5}
    assert abs(first["t"] - time.time()) < 30 and first["time"].endswith("Z")
    assert mine[1]["detail"] == "arrived" and mine[1]["by"] == "robot"
    # shown to operators, not to viewers or anonymous callers
    status, body = op.request("GET", "/api/audit?limit=10")
    assert status == 200 and [r["result"] for r in body["items"] if r.get("request_id") == rid] == ["sent", "done"]
    v = Client(monitor.url)
    v.login("victor")
    assert v.request("GET", "/api/audit")[0] == 403 and Client(monitor.url).request("GET", "/api/audit")[0] == 403


def test_a_user_added_while_running_can_log_in(monitor):
    assert Client(monitor.url).login("walt", "walt-password-77")[0] == 401
    add_user(Path(monitor.command_log).parent / "monitor.yaml", "walt", "viewer", "walt-password-77")
    assert Client(monitor.url).login("walt", "walt-password-77")[1]["role"] == "viewer"


def test_legacy_token_logs_in_as_its_operator(monitor):
    c = Client(monitor.url)
    status, body = c.login("", OPERATOR["token"])
    assert status == 200 and body == {"role": "operator", "name": "alice", "via": "token", "csrf": body["csrf"]}
    assert c.command("stop", csrf=False)[0] == 403  # a session from a token needs the CSRF token as well
    assert c.command("stop")[0] == 200


def test_operator_page_logs_in_commands_and_sees_the_audit_log(page, monitor):
    assert page.is_hidden("#audit-panel")
    page.fill("#login-name", "victor")
    page.fill("#login-password", USERS["victor"][1])
    page.click("#login-btn")
    page.wait_for_function("document.getElementById('role-badge').textContent === 'viewer victor'")
    assert page.is_hidden("#audit-panel") and "locked" in page.get_attribute("#robot-panel", "class")
    page.click("#btn-stop")
    page.wait_for_function("document.getElementById('cmd-state').textContent.startsWith('stop: refused - a viewer')")
    page.click("#logout-btn")
    page.wait_for_function("document.getElementById('role-badge').textContent === 'viewer'")
    page.fill("#login-name", "alice")
    page.fill("#login-password", USERS["alice"][1])
    page.click("#login-btn")
    page.wait_for_function("document.getElementById('role-badge').textContent === 'operator alice'")
    assert page.is_visible("#audit-panel")
    assert page.evaluate("document.cookie") == ""  # HttpOnly: the page's script never sees the session
    page.click("#btn-home")
    page.wait_for_selector("#audit li[data-result='sent']:has-text('home')", timeout=10000)
    top = page.inner_text("#audit li:first-child")
    assert "alice" in top and "home -> sent" in top
    assert page.locator("#audit li[data-result='refused']:has-text('victor')").count() >= 1


def test_login_rate_limit(monitor):
    """Last in the module: the client address is locked out for login_window_s (4 s here)."""
    c = Client(monitor.url)
    for _ in range(4):
        assert c.login("alice", "not-her-password")[0] == 401
    status, body = c.login("alice")  # the right password, but too many failures: not even checked
    assert status == 429 and "try again" in body["detail"] and int(c.last_headers["Retry-After"]) >= 1
    assert Client(monitor.url).login("victor")[0] == 429  # the same client address
    time.sleep(4.2)
    assert c.login("alice")[0] == 200
