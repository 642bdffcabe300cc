"""``dps demo``: the whole system simulated on this machine, as separate processes over loopback Zenoh.

Starts a router, the fusion server, the simulator (which starts the simulated agents), and the monitor page;
prints what runs where; stops everything on Ctrl-C (or after ``--duration``) leaving no process behind.
The scenario starts once every simulated agent reports ``ready`` (their start-up work done); state changes
are printed as they happen, and an agent that fails (or is not ready within ``--ready-timeout``) is named with
its reason and makes the exit status 1. With ``--headless --duration S`` it ends with a one-line score of the
fused tracks against ground truth, S seconds after the scenario's start.
"""

# The launcher of every part, so it sits above them, beside the simulator's runner (runner.py, which it resembles
# and starts): it may import common, fusion_server (the score) and the simulator.

from __future__ import annotations

import argparse
import json
import secrets
import shutil
import socket
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from common.messages import AgentStatus, GroundTruth, ScenarioStart, Track
from common.net import free_port, wait_tcp

SITE = "demo"


@dataclass
class Component:
    """One process of the demo."""

    name: str
    module: str  # must be importable for the component to run (a part that has not landed is skipped)
    argv: list[str]  # arguments of 'dps', or the whole command line when ``external``
    config: dict[str, Any] | None = None
    where: str = ""
    external: bool = False
    proc: subprocess.Popen | None = field(default=None, repr=False)


class Launcher:
    """Starts components as process groups and stops them all (children of children included)."""

    def __init__(self, workdir: Path, quiet: bool):
        self.workdir = workdir
        self.quiet = quiet
        self.components: list[Component] = []

    def start(self, c: Component) -> bool:
        argv = list(c.argv)
        if c.config is not None:
            path = self.workdir / f"{c.name}.yaml"
            path.write_text(yaml.safe_dump(c.config, sort_keys=False))
            argv += ["--config", str(path)]
        log = open(self.workdir / f"{c.name}.log", "ab")  # a restarted component appends
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        c.proc = subprocess.Popen(
            argv if c.external else [sys.executable, "-m", "common.cli", *argv],
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env,
        )
        self.components.append(c)
        print(f"  - {c.name}: pid {c.proc.pid}{'  ' + c.where if c.where else ''}  (log {log.name})", flush=True)
        return True

    def dead(self) -> list[Component]:
        return [c for c in self.components if c.proc is not None and c.proc.poll() is not None]

    def stop_all(self, timeout_s: float = 10.0) -> None:
        for c in reversed(self.components):
            if c.proc is not None and c.proc.poll() is None:
                try:
                    os.killpg(c.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for c in reversed(self.components):
            if c.proc is None:
                continue
            try:
                c.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            # whatever is left of the group (the simulator's agents included) is killed
            try:
                os.killpg(c.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            if c.proc.poll() is None:
                c.proc.wait(5)


class Recorder:
    """The demo's own bus node: keeps truth and tracks for the closing score, and follows every process's
    lifecycle state (printed when it changes) and the scenario's start."""

    def __init__(self) -> None:
        self.truth: list[GroundTruth] = []
        self.tracks: list[Track] = []
        self.lock = threading.Lock()
        self.states: dict[str, tuple[str, str]] = {}  # agent -> (state, reason)
        self.t_first_status: dict[str, float] = {}  # agent -> monotonic time of its first status
        self.started = threading.Event()  # a scenario round has started
        self._t0_seen: set[float] = set()
        self._said: dict[str, float] = {}  # agent -> monotonic time its state was last printed

    REASON_REPEAT_S = 15.0  # a new reason within the same state is printed at most this often per agent

    def on_status(self, st: AgentStatus) -> None:
        now = time.monotonic()
        with self.lock:
            first = self.t_first_status.setdefault(st.agent, now)
            before = self.states.get(st.agent)
            self.states[st.agent] = (st.state, st.reason)
            new_state = before is None or before[0] != st.state
            say = new_state or (before[1] != st.reason and now - self._said.get(st.agent, -1e9) >= self.REASON_REPEAT_S)
            if say:
                self._said[st.agent] = now
        if say and st.role != "launcher":
            note = f": {st.reason}" if st.reason else ""
            since = f" ({now - first:.1f} s after its first status)" if st.state == "ready" and before else ""
            print(f"  {st.agent} ({st.role}) is {st.state}{note}{since}", flush=True)

    def on_start(self, msg: ScenarioStart) -> None:
        with self.lock:
            new = msg.t0_unix not in self._t0_seen
            self._t0_seen.add(msg.t0_unix)
        if new:
            print(f"scenario '{msg.scenario}' (seed {msg.seed}) starts in {msg.t0_unix - time.time():.1f} s", flush=True)
            self.started.set()

    def failed(self) -> list[str]:
        with self.lock:
            return [f"{a} failed: {r}" if r else f"{a} failed" for a, (s, r) in self.states.items() if s == "failed"]

    def on_truth(self, msg: GroundTruth) -> None:
        with self.lock:
            self.truth.append(msg)

    def on_track(self, msg: Track) -> None:
        with self.lock:
            self.tracks.append(msg)


def score_line(rec: Recorder, workdir: Path) -> str:
    """One line: GOSPA and friends when the scorer has landed, else what was seen."""
    from common.codec import write_jsonl

    with rec.lock:
        truth, tracks = list(rec.truth), list(rec.tracks)
    write_jsonl(workdir / "truth.jsonl", truth)
    write_jsonl(workdir / "tracks.jsonl", tracks)
    intruder_tracks = {t.id for t in tracks if t.entity is None}
    base = f"truth states {len(truth)}, track states {len(tracks)}, intruder track ids {len(intruder_tracks)}"
    if not truth:
        return f"score: {base} (no ground truth published)"
    from fusion_server import score

    summary = score.score_files(workdir / "truth.jsonl", workdir / "tracks.jsonl")
    return "score: " + score.one_line(summary) + f" | {base}"


def _failure_lines(sim_log: Path) -> list[str]:
    """The simulator's lines (every round's) that name an agent that failed or was not ready in time."""
    try:
        text = sim_log.read_text(errors="replace")
    except OSError:
        return []
    keys = (" failed at start ", " failed (exit code ", " was not ready within ")
    return [ln.strip().lstrip("- ") for ln in text.splitlines() if any(k in ln for k in keys)]


def missing_tools() -> list[str]:
    """What the simulated site needs from Debian and this machine lacks, in words."""
    out = []
    if shutil.which("espeak-ng") is None:
        out.append("espeak-ng is not installed: the simulated acoustic agent cannot render voices "
                   "(bash deploy/install.sh installs it)")
    return out


def _chronyd(workdir: Path) -> tuple[Component, str] | None:
    """A local NTP server (Debian's chronyd, no root needed) so the demo's clocks really synchronise."""
    exe = shutil.which("chronyd") or ("/usr/sbin/chronyd" if Path("/usr/sbin/chronyd").exists() else None)
    if exe is None:
        return None
    port = free_port(0, socket.SOCK_DGRAM)
    ntp_dir = workdir / "ntp"
    ntp_dir.mkdir(exist_ok=True)
    os.chmod(ntp_dir, 0o777)  # chronyd drops to 'nobody'
    conf = ntp_dir / "chrony.conf"
    conf.write_text(f"port {port}\nbindaddress 127.0.0.1\ncmdport 0\nlocal stratum 8\nallow 127.0.0.1\n"
                    f"driftfile {ntp_dir}/drift\npidfile {ntp_dir}/chronyd.pid\n")
    server = f"127.0.0.1:{port}"
    cmd = [exe, "-d", "-x", "-U", "-u", "nobody", "-f", str(conf)]
    return Component("ntp", "", cmd, where=f"NTP {server}", external=True), server


def _site_polygon(name: str) -> list[list[float]]:
    """The scenario room's floor polygon (site frame, m), the fusion server's site area."""
    from agents.sim.scenario import load_scenario

    return [[float(x), float(y)] for x, y in load_scenario(name).room.polygon_m]


def _site_pki(directory: Path, scenario: str) -> None:
    """A throwaway PKI for this run (common/pki.py): a CA and one certificate per process, named by its agent id,
    with the role the router's access control grants it (common/acl.py)."""
    from agents.sim.runner import agent_specs
    from agents.sim.scenario import load_scenario
    from common import pki

    pki.init(directory, force=True)
    pki.issue(directory, "router", ["router"])
    for name, roles in (("fusion", ["fusion"]), ("monitor", ["monitor"]), ("demo", ["sim"]), ("sim", ["sim"])):
        pki.issue(directory, name, roles)
    for role, agent_id, _ in agent_specs(load_scenario(scenario)):
        pki.issue(directory, agent_id, [role, "sim"] if role == "robot" else [role])  # (the robot: its true pose)


def _scenario_file(name: str) -> str:
    """The scenario file the monitor draws the site plan from."""
    from agents.sim.scenario import scenario_path

    return str(scenario_path(name))


def run(args: argparse.Namespace) -> int:
    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="dps-demo-"))
    workdir.mkdir(parents=True, exist_ok=True)
    port = free_port(7447)
    secure = not args.insecure
    endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    plain_bus = {"mode": "peer", "connect": [endpoint], "multicast_scouting": False, "insecure": True}
    pki_dir = workdir / "pki"
    if secure:
        _site_pki(pki_dir, args.scenario)

    def bus_of(name: str) -> dict:
        """The bus section of one process: a TLS client with its own certificate, or the plain bus (--insecure)."""
        if not secure:
            return plain_bus
        from common.pki import client_bus

        return client_bus(pki_dir, name, endpoint)

    password = secrets.token_urlsafe(12)  # the demo operator's password, printed below
    launcher = Launcher(workdir, quiet=args.headless)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())

    print(f"DPS demo: scenario '{args.scenario}' seed {args.seed}, site '{SITE}', work dir {workdir}", flush=True)
    for line in missing_tools():
        print(f"  ! {line}", flush=True)
    rc = 0
    try:
        router_args = ["router", "--listen", endpoint]
        if secure:  # mutual TLS, and Zenoh access control by certificate name (common/acl.py)
            router_args += ["--pki", str(pki_dir), "--site", SITE]
        launcher.start(Component("router", "common.router", router_args, where=endpoint))
        if not wait_tcp(port, 20):
            print("the router did not start; see router.log", flush=True)
            return 1
        ntp = _chronyd(workdir)
        clock: dict[str, Any] = {}
        if ntp is not None and launcher.start(ntp[0]):
            clock = {"servers": [ntp[1]], "interval_s": 16.0, "retry_s": 2.0}
        else:
            print("  - ntp: chronyd not installed, clocks stay unsynchronised (apt-get install chrony)", flush=True)
        ntp_args = [a for server in clock.get("servers", []) for a in ("--ntp", server)]
        launcher.start(Component(
            "fusion", "fusion_server.service", ["fusion", "run"],
            config={"agent_id": "fusion", "site": SITE, "bus": bus_of("fusion"), "clock": clock,
                    "snapshot_dir": str(workdir / "fusion-state"),  # (a new demo never restores an older one's tracks)
                    "tracker": {"motion": "imm", "q_m2ps3": 1.0, "site_polygon_m": _site_polygon(args.scenario)}},
            # site_polygon_m: the room's floor; a position outside the walls is no person (site_area.py)
            # q 1.0 (default 0.5): the demo's one camera runs at 3-5 processed frames/s on a busy machine, and the
            # walker's turns between those frames need the larger acceleration noise (one track id instead of 2
            # on a recorded round, GOSPA 0.174 -> 0.091 m; the benchmark's 10-15 Hz sensors keep 0.5)
        ))
        def sim(round_no: int) -> Component:
            # The scenario starts once every simulated agent is ready, runs to its end, then the demo starts it
            # again (a fresh intruder) until stopped.
            return Component(
                "sim", "agents.sim.runner",
                ["sim", "--scenario", args.scenario, "--seed", str(args.seed + round_no), "--site", SITE,
                 "--connect", endpoint, "--exit-at-end", "--ready-timeout-s", f"{args.ready_timeout:g}", *ntp_args,
                 *(["--pki", str(pki_dir)] if secure else []),
                 "--workdir", str(workdir / "sim" / f"round-{round_no}"),
                 "--record", str(workdir / "record" / f"round-{round_no}")],
            )

        round_no = 0
        launcher.start(sim(round_no))
        if not args.headless:
            web_port = free_port(args.port)
            if web_port != args.port:
                print(f"  (port {args.port} is busy: the monitor uses {web_port})", flush=True)
            from fusion_server.monitor.accounts import UserStore

            # a named operator (argon2id-hashed in the users file next to the monitor's config) and HTTPS with a
            # self-signed certificate made in the work dir
            UserStore(workdir / "monitor_users.json").add("demo", password, "operator")
            launcher.start(Component(
                "monitor", "fusion_server.monitor.server",
                ["monitor", "--port", str(web_port), "--bind", args.bind],
                config={"agent_id": "monitor", "site": SITE, "bus": bus_of("monitor"), "clock": clock,
                        "site_plan": _scenario_file(args.scenario), "tls": "self_signed"},
                where=f"https://{args.bind}:{web_port}",
            ))
        from common.bus import BusConfig
        from common.clock import ClockConfig
        from common.node import Node, NodeConfig

        rec = Recorder()
        cfg = NodeConfig(agent_id="demo", site=SITE, bus=BusConfig(**bus_of("demo")), clock=ClockConfig(**clock),
                         log_level="WARNING")
        with Node(cfg, role="launcher", install_signals=False) as node:
            node.set_state("ready")
            node.subscribe(node.keys.truth, rec.on_truth, GroundTruth)
            node.subscribe(node.keys.tracks, rec.on_track, Track)
            node.subscribe(node.keys.status_all, rec.on_status, AgentStatus)
            node.subscribe(node.keys.sim_start, rec.on_start, ScenarioStart)
            if not args.headless:
                print(f"open https://{args.bind}:{web_port} in a browser (a self-signed certificate: accept it once; "
                      f"log in as demo, password {password}); Ctrl-C stops everything", flush=True)
            print("waiting for every agent to be ready (the scenario starts then)...", flush=True)
            deadline = None  # --duration counts from the scenario's first start
            said: set[str] = set()
            while not stop.wait(0.2):
                for line in _failure_lines(workdir / "sim.log"):  # the simulator names failed or slow agents
                    if line not in said:
                        said.add(line)
                        print(f"FAILED: {line}", flush=True)
                        rc = 1
                if deadline is None and args.duration and rec.started.is_set():
                    deadline = time.monotonic() + args.duration
                if deadline is not None and time.monotonic() >= deadline:
                    break
                dead = launcher.dead()
                rounds = [c for c in dead if c.name == "sim" and c.proc.returncode in (0, 1)]
                for c in rounds:
                    if c.proc.returncode == 1:  # a round in which an agent failed: say who, and go on
                        rc = 1
                    launcher.components.remove(c)
                    round_no += 1
                    print(f"scenario ended; starting it again (round {round_no})", flush=True)
                    launcher.start(sim(round_no))
                dead = [c for c in dead if c not in rounds]
                if dead:
                    for c in dead:
                        print(f"FAILED: {c.name} exited with code {c.proc.returncode}; see "
                              f"{workdir / (c.name + '.log')}", flush=True)
                    rc = 1
                    break
        print("stopping...", flush=True)
        launcher.stop_all()
        for line in _failure_lines(workdir / "sim.log"):
            if line not in said:
                print(f"FAILED: {line}", flush=True)
                rc = 1
        for line in rec.failed():
            print(f"FAILED: {line}", flush=True)
            rc = 1
        if args.duration or args.headless:
            print(score_line(rec, workdir), flush=True)
    finally:
        launcher.stop_all()
    summary = {c.name: {"pid": c.proc.pid, "returncode": c.proc.returncode}
               for c in launcher.components if c.proc is not None}
    (workdir / "processes.json").write_text(json.dumps(summary))
    print("all processes stopped", flush=True)
    return rc


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the whole system simulated on this machine", description=__doc__)
    p.add_argument("--scenario", default="one_intruder", help="simulator scenario (see 'dps sim list')")
    p.add_argument("--seed", type=int, default=1, help="random seed of the scenario")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop S seconds after the scenario starts (it starts once every agent is ready)")
    p.add_argument("--ready-timeout", type=float, default=300.0, metavar="S",
                   help="stop (exit 1, naming the agent) when an agent is not ready S seconds after its start")
    p.add_argument("--headless", action="store_true", help="no monitor page (scripted runs)")
    p.add_argument("--insecure", action="store_true",
                   help="plain TCP bus without certificates (development only; by default the demo makes a throwaway "
                        "PKI in its work dir: mutual TLS and the router's access control, as a real site runs)")
    p.add_argument("--port", type=int, default=8080, help="monitor port")
    p.add_argument("--bind", default="127.0.0.1", help="monitor bind address")
    p.add_argument("--workdir", help="where configs, logs and recordings go (default: a new temp dir)")
    p.set_defaults(func=run)
