"""``dps sim --scenario NAME``: run a scenario live: publish ground truth and spawn the simulated agents.

The runner is the truth publisher: one bus node (role ``sim``) that publishes a
:class:`~common.messages.GroundTruth` on ``dps/<site>/truth`` at ``truth_rate_hz``. Every simulated agent
is a separate OS process started with ``subprocess`` (``python -m <module> --config <file>``) whose config
is the agent's normal config with a ``source:`` section that is a :class:`~agents.sim.source.SimSourceConfig`
(scenario, seed, the shared ``t0_unix``, speed, sensor id): each agent renders its own raw sensor stream
in-process from the same deterministic world and runs exactly the code of a real agent.

Time: scenario second ``t_s`` happens at UNIX ``t0_unix + t_s / speed`` for every process; truth messages
carry that time and velocities in metres per *wall-clock* second (scenario velocity x speed).

``--record DIR`` writes ``truth.jsonl``, ``measurements.jsonl``, ``tracks.jsonl``, ``events.jsonl`` and
``status.jsonl`` (JSON Lines of the messages) for ``dps fusion replay``, ``dps score`` and the live benchmark,
and the same messages as one MCAP file ``recording.mcap`` (``common.recording``: a channel per key, JSON
schemas, tracks also as ``foxglove.SceneUpdate``; Foxglove opens it, ``dps play`` replays it);
``--record-format jsonl|mcap|both`` (default both) chooses. Each recorded measurement and track carries
``attrs["rx_t"]``, the UNIX time it reached the recorder (in MCAP also its log time).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable

import yaml

from agents.sim.scenario import Scenario, load_scenario
from agents.sim.source import ScenarioClock, SimSourceConfig
from agents.sim.world import World
from common.cli import module_exists
from common.clock import ClockConfig
from common.messages import AgentStatus, Event, ScenarioStart
from common.net import free_port

FAST_SPEED = 4.0
TRUTH_SOURCE = "sim"

#: role -> module run as ``python -m <module> --config <file>``. Roles whose module is not importable yet
#: are skipped (with a line saying so).
AGENT_MODULES: dict[str, str] = {
    "vision": "agents.vision.main",
    "acoustic": "agents.acoustic.main",
    "robot": "agents.robot.main",
}


def agent_specs(sc: Scenario) -> list[tuple[str, str, str]]:
    """(role, agent_id, sensor id) of every simulated agent of a scenario."""
    specs = [("vision", c.id, c.id) for c in sc.sensors.cameras]
    specs += [("acoustic", a.id, a.id) for a in sc.sensors.arrays]
    if sc.robot is not None:
        specs.append(("robot", sc.robot.id, sc.robot.camera_id))
    return specs


def agent_config(role: str, agent_id: str, sensor: str, site: str, bus: dict, source: SimSourceConfig,
                 log_level: str = "INFO", ntp_servers: list[str] | None = None) -> dict[str, Any]:
    """The config file of one simulated agent (NodeConfig fields + ``source``)."""
    cfg = {"agent_id": agent_id, "site": site, "bus": bus, "log_level": log_level, "source": source.model_dump()}
    if role == "acoustic":
        from agents.sim.acoustics import installer_localizer

        loc = installer_localizer(load_scenario(source.scenario))
        if loc:
            cfg["localizer"] = loc
    if role == "robot":
        head = load_scenario(source.scenario).robot.head
        if head is not None:  # the scenario's robot has a head (issue 23)
            cfg["head"] = dict(head)
    if ntp_servers:
        cfg["clock"] = {"servers": list(ntp_servers)}
    return cfg


class JsonlRecorder:
    """Appends messages to ``<dir>/<name>.jsonl`` from any thread."""

    STAMPED = ("measurements", "tracks")  # their messages get attrs["rx_t"] (arrival, UNIX s)

    def __init__(self, out_dir: Path):
        from common.codec import to_json_line

        self._line = to_json_line
        out_dir.mkdir(parents=True, exist_ok=True)
        self._files = {n: open(out_dir / f"{n}.jsonl", "a", encoding="utf-8")
                       for n in ("truth", "measurements", "tracks", "events", "status")}
        self._lock = threading.Lock()
        self.counts = {n: 0 for n in self._files}

    def writer(self, name: str) -> Callable[[Any], None]:
        stamp = name in self.STAMPED

        def write(msg: Any) -> None:
            if stamp:
                msg.attrs["rx_t"] = time.time()
            self.write(name, msg)
        return write

    def write(self, name: str, msg: Any) -> None:
        """Append ``msg`` to ``<name>.jsonl`` as it is (no arrival stamp)."""
        line = self._line(msg)
        with self._lock:
            self._files[name].write(line + "\n")
            self.counts[name] += 1

    def flush(self) -> None:
        with self._lock:
            for f in self._files.values():
                f.flush()

    def close(self) -> None:
        with self._lock:
            for f in self._files.values():
                f.close()


RECORD_FORMATS = ("jsonl", "mcap", "both")
MCAP_NAME = "recording.mcap"


class SimRecorder:
    """The runner's ``--record``: JSON Lines (:class:`JsonlRecorder`), one MCAP file (``recording.mcap``, by
    :class:`common.recording.mcap_writer.McapRecorder`, on the bus keys of the messages), or both."""

    STAMPED = JsonlRecorder.STAMPED

    def __init__(self, out_dir: Path, fmt: str, site: str):
        from common.bus import Keys

        if fmt not in RECORD_FORMATS:
            raise ValueError(f"record format '{fmt}' not in {RECORD_FORMATS}")
        out_dir.mkdir(parents=True, exist_ok=True)
        self.keys = Keys(site)
        self.jsonl = JsonlRecorder(out_dir) if fmt in ("jsonl", "both") else None
        self.mcap = None
        if fmt in ("mcap", "both"):
            from common.recording.mcap_writer import McapRecorder

            self.mcap = McapRecorder(out_dir, name=MCAP_NAME, metadata={"site": site, "source": "dps sim"})

    def key(self, name: str, msg: Any) -> str:
        """The bus key a recorded message came on (by stream name and the message's agent)."""
        if name == "measurements":
            return self.keys.measurement(msg.agent)
        if name == "status":
            return self.keys.status(msg.agent)
        return {"truth": self.keys.truth, "tracks": self.keys.tracks, "events": self.keys.events}[name]

    def writer(self, name: str) -> Callable[[Any], None]:
        stamp = name in self.STAMPED

        def write(msg: Any) -> None:
            t_ns = time.time_ns()
            if stamp:
                msg.attrs["rx_t"] = t_ns / 1e9
            if self.jsonl is not None:
                self.jsonl.write(name, msg)
            if self.mcap is not None:
                self.mcap.put(self.key(name, msg), msg, t_ns)
        return write

    @property
    def counts(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.jsonl.counts) if self.jsonl is not None else {}
        if self.mcap is not None:
            out[MCAP_NAME] = self.mcap.stats()["written"]
        return out

    def flush(self) -> None:
        if self.jsonl is not None:
            self.jsonl.flush()

    def close(self) -> None:
        if self.jsonl is not None:
            self.jsonl.close()
        if self.mcap is not None:
            self.mcap.close()


def truth_message(world: World, clock: ScenarioClock, t_s: float, with_robot: bool = True):
    """Truth at scenario time ``t_s`` stamped in wall-clock time with wall-clock velocities.

    ``with_robot=False`` leaves the robot out: when a robot agent drives it, that agent publishes its pose.
    """
    g = world.truth_at(t_s, t0_unix=0.0)
    g.t = clock.unix_at(t_s)
    if not with_robot:
        g.objects = [o for o in g.objects if o.kind != "robot"]
    if clock.speed != 1.0:
        g.objects = [dataclasses.replace(o, vx_mps=o.vx_mps * clock.speed, vy_mps=o.vy_mps * clock.speed)
                     for o in g.objects]
    return g


class AgentWatcher:
    """The last status of every agent on the bus (the simulator waits for its agents to be ready)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.last: dict[str, Any] = {}  # agent id -> AgentStatus

    def on_status(self, st: Any) -> None:
        with self._lock:
            self.last[st.agent] = st

    def state(self, agent: str) -> tuple[str, str]:
        """(state, reason) of an agent's last status; ("unknown", "no status yet") before one."""
        with self._lock:
            st = self.last.get(agent)
        return ("unknown", "no status yet") if st is None else (st.state, st.reason)

    def not_ready(self, agents: list[str]) -> list[str]:
        return [a for a in agents if self.state(a)[0] not in ("ready", "degraded")]


#: the line ``Node.set_state`` logs for a failure: "<role> '<agent>' is failed: <reason>"
_FAILED_LINE = re.compile(r"'(?P<agent>[^']+)' is failed: (?P<reason>.*)$")


def describe(agent: str, watcher: AgentWatcher, workdir: Path) -> str:
    """Why an agent is not working, in words: its last state and reason; else the failure its log states (the
    status it published last may not have reached the bus before it exited); else the last line of its log."""
    state, reason = watcher.state(agent)
    if state in ("failed", "starting", "degraded") and reason:
        return f"{state}: {reason}"
    log_path = workdir / f"{agent}.log"
    try:
        lines = [ln for ln in log_path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        lines = []
    for ln in reversed(lines):
        m = _FAILED_LINE.search(ln)
        if m and m.group("agent") == agent:
            return f"failed: {m.group('reason')[:300]}"
    return f"{state} ({reason})" + (f"; last log line: {lines[-1][-200:]}" if lines else "")


#: agent id -> how it failed ({"text", "exit_code", "at_start"}), in this runner's status extra["failed_agents"]
#: (a monitor that joins later still learns it) and as one ``agent_failed`` Event each
FAILED_AGENTS: dict[str, dict] = {}


def report_failure(node: Any, agent_id: str, proc: subprocess.Popen, watcher: AgentWatcher, workdir: Path,
                   at_start: bool) -> None:
    """Say by name that a spawned agent exited: in the terminal, in this runner's status (``failed_agents``)
    and as an ``agent_failed`` Event on the bus (a killed agent cannot say it itself)."""
    code = proc.returncode
    how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
    what = f"{agent_id} failed{' at start' if at_start else ''} ({how}): {describe(agent_id, watcher, workdir)}"
    print(f"  - {what}; see {workdir / (agent_id + '.log')}", flush=True)
    FAILED_AGENTS[agent_id] = {"text": what, "exit_code": code, "at_start": at_start}
    try:
        node.publish(node.keys.events, Event(t=node.clock.now(), kind="agent_failed", text=what,
                                             attrs={"agent": agent_id, "exit_code": code, "at_start": at_start},
                                             source=node.cfg.agent_id))
    except Exception:  # the terminal line above is what counts; the bus may be gone
        pass


def wait_until_ready(node: Any, watcher: AgentWatcher, children: list[tuple[str, subprocess.Popen]],
                     workdir: Path, timeout_s: float) -> tuple[float, set[str]]:
    """Wait until every spawned agent reports ready (or degraded), or has exited, or ``timeout_s`` passed.

    Returns the scenario's t0_unix and the agents that failed (exited, said by name as they go) or were not ready
    in time (said by name): the scenario then runs with the others."""
    t_start = time.monotonic()
    next_note = t_start + 5.0
    failed: set[str] = set()
    while not node.stop_event.is_set():
        for agent_id, proc in children:
            if agent_id not in failed and proc.poll() is not None:
                failed.add(agent_id)
                report_failure(node, agent_id, proc, watcher, workdir, at_start=True)
        waiting = [a for a in watcher.not_ready([a for a, _ in children]) if a not in failed]
        if not waiting:
            if len(failed) < len(children):
                print(f"every agent is ready after {time.monotonic() - t_start:.1f} s", flush=True)
            break
        now = time.monotonic()
        if now - t_start > timeout_s:
            for a in waiting:
                print(f"  - {a} was not ready within {timeout_s:g} s: {describe(a, watcher, workdir)}", flush=True)
            failed.update(waiting)
            break
        if now >= next_note:
            next_note = now + 5.0
            print("waiting for " + ", ".join(f"{a} ({describe(a, watcher, workdir)})" for a in waiting), flush=True)
        node.wait(0.1)
    return time.time() + 1.0, failed  # the ScenarioStart reaches every agent before t0


def _run_truth(node: Any, args: argparse.Namespace, sc: Scenario, world: World, clock: ScenarioClock, t0: float,
               start: Any, children: list[tuple[str, subprocess.Popen]], workdir: Path,
               recorder: SimRecorder | None, robot_agent: bool, watcher: AgentWatcher,
               exited: set[str]) -> int:
    """Publish ground truth at ``truth_rate_hz`` (and the ScenarioStart every second) until the end; an agent
    that exits meanwhile (not in ``exited`` yet) is reported by name and makes the return code 1."""
    period = 1.0 / args.truth_rate_hz
    rc = 0
    next_start = 0.0
    k = max(0, int((time.time() - t0) / period))  # joining late: start at the current tick
    while not node.stop_event.is_set():
        if time.monotonic() >= next_start:
            start.t = time.time()
            node.publish(node.keys.sim_start, start)
            next_start = time.monotonic() + 1.0
        t_wall = t0 + k * period
        wait = t_wall - time.time()
        if wait > 0 and node.wait(min(wait, 1.0)):
            break
        if wait > 1.0:
            continue
        t_s = (t_wall - t0) * clock.speed
        if t_s > sc.duration_s:
            if args.exit_at_end:
                break
            t_s = sc.duration_s  # hold the final state until stopped
        g = truth_message(world, clock, t_s, with_robot=not robot_agent)
        g.t = t_wall
        g.source = TRUTH_SOURCE
        node.publish(node.keys.truth, g)
        if recorder is not None:
            recorder.writer("truth")(g)
            if k % 10 == 0:
                recorder.flush()
        for agent_id, proc in children:
            if agent_id not in exited and proc.poll() is not None:
                exited.add(agent_id)
                report_failure(node, agent_id, proc, watcher, workdir, at_start=False)
                rc = 1
        k += 1
    return rc


def run(args: argparse.Namespace) -> int:
    from common.bus import BusConfig
    from common.messages import GroundTruth, Measurement, Track
    from common.node import Node, NodeConfig

    try:
        sc = load_scenario(args.scenario)
    except ValueError as exc:
        print(f"dps sim: {exc}", file=sys.stderr)
        return 2
    world = World(sc, args.seed)
    # agents load the same file: a shipped name stays a name, a path becomes absolute
    scen_ref = str(Path(args.scenario).resolve()) if Path(args.scenario).suffix in (".yaml", ".yml") else sc.name
    speed = FAST_SPEED if args.fast else args.speed
    site = args.site or sc.site
    listen = list(args.listen or [])
    connect = list(args.connect or [])
    pki_dir = getattr(args, "pki", None)
    if pki_dir and (len(connect) != 1 or listen):
        print("dps sim: --pki needs exactly one --connect tls/HOST:PORT (the secured router) and no --listen",
              file=sys.stderr)
        return 2
    if not connect and not listen:
        listen = [f"tcp/127.0.0.1:{free_port()}"]
    bus = {"mode": "peer", "connect": connect + listen, "multicast_scouting": False}

    def bus_of(agent_id: str) -> dict:
        """The bus section of one process: with --pki a TLS client with its own certificate (its name = its id)."""
        if pki_dir:
            from common.pki import client_bus

            return client_bus(pki_dir, agent_id, connect[0])
        return bus

    t0 = args.t0 if args.t0 is not None else math.nan  # without --t0: once every agent is ready
    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="dps-sim-"))
    workdir.mkdir(parents=True, exist_ok=True)
    modules = dict(AGENT_MODULES)
    for item in args.agent_module or []:
        role, _, module = item.partition("=")
        if role not in modules or not module:
            print(f"dps sim: --agent-module {item!r}: expected ROLE=MODULE with ROLE in {sorted(modules)}",
                  file=sys.stderr)
            return 2
        modules[role] = module
    roles = set(args.agents.split(",")) if args.agents else set(modules)
    if args.no_agents:
        roles = set()

    when = f"t0 {t0:.3f}" if args.t0 is not None else "starts when every agent is ready"
    print(f"dps sim: scenario '{sc.name}' seed {args.seed} speed {speed:g} site '{site}' "
          f"{when} ({sc.duration_s:g} s); bus {', '.join(bus['connect'])}; work dir {workdir}", flush=True)
    children: list[tuple[str, subprocess.Popen]] = []
    recorder = SimRecorder(Path(args.record), getattr(args, "record_format", "both"), site) if args.record else None
    own_bus = (BusConfig(**bus_of(args.agent_id)) if pki_dir
               else BusConfig(mode="peer", listen=listen, connect=connect, multicast_scouting=False))
    node_cfg = NodeConfig(agent_id=args.agent_id, site=site, bus=own_bus,
                          clock=ClockConfig(servers=args.ntp or []), log_level=args.log_level)
    rc = 0
    await_start = args.t0 is None
    with Node(node_cfg, role="sim") as node:
        watcher = AgentWatcher()
        if recorder is not None:
            write_status = recorder.writer("status")
            node.subscribe(node.keys.status_all, lambda st: (watcher.on_status(st), write_status(st)), AgentStatus)
        else:
            node.subscribe(node.keys.status_all, watcher.on_status, AgentStatus)
        if recorder is not None:
            node.subscribe(node.keys.measurements_all, recorder.writer("measurements"), Measurement)
            node.subscribe(node.keys.tracks, recorder.writer("tracks"), Track)
            node.subscribe(node.keys.events, recorder.writer("events"), Event)
            record_truth = recorder.writer("truth")
            # truth published by others (the robot agent's true pose) is recorded too; ours is written below
            node.subscribe(node.keys.truth, lambda g: record_truth(g) if g.source != TRUTH_SOURCE else None,
                           GroundTruth)
        robot_agent = False
        for role, agent_id, sensor in agent_specs(sc):
            if role not in roles:
                continue
            module = modules[role]
            if not module_exists(module):
                print(f"  - {role} {agent_id}: skipped ({module} has not landed)", flush=True)
                continue
            src = SimSourceConfig(scenario=scen_ref, seed=args.seed, t0_unix=None if await_start else t0,
                                  speed=speed, sensor=sensor, await_start=await_start)
            path = workdir / f"{agent_id}.yaml"
            path.write_text(yaml.safe_dump(
                agent_config(role, agent_id, sensor, site, bus_of(agent_id), src, args.log_level, args.ntp),
                sort_keys=False))
            logf = open(workdir / f"{agent_id}.log", "wb")
            proc = subprocess.Popen([sys.executable, "-m", module, "--config", str(path)], stdout=logf,
                                    stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
            logf.close()  # the child keeps its own descriptor
            children.append((agent_id, proc))
            robot_agent = robot_agent or role == "robot"
            print(f"  - {role} {agent_id}: pid {proc.pid} (config {path}, log {logf.name})", flush=True)
        node.status_extra = lambda: {"scenario": sc.name, "children": len(children),
                                     "waiting_for": watcher.not_ready([a for a, _ in children]),
                                     "failed_agents": dict(FAILED_AGENTS)}
        failed: set[str] = set()
        if await_start:
            node.set_state("starting", "waiting for the simulated agents to be ready")
            t0, failed = wait_until_ready(node, watcher, children, workdir, args.ready_timeout_s)
        if not node.stop_event.is_set():
            if failed:
                node.set_state("degraded", "running without " + ", ".join(sorted(failed)))
            else:
                node.set_state("ready")
            start = ScenarioStart(t=time.time(), scenario=scen_ref, seed=args.seed, t0_unix=t0, speed=speed,
                                  source=args.agent_id)
            print(f"scenario starts at {t0:.3f} (UNIX s)" + (f" without {', '.join(sorted(failed))}" if failed else ""),
                  flush=True)
            rc = _run_truth(node, args, sc, world, ScenarioClock(SimSourceConfig(
                scenario=sc.name, sensor="-", t0_unix=t0, speed=speed)), t0, start, children, workdir, recorder,
                robot_agent, watcher, failed)
        rc = 1 if failed else rc
    for agent_id, proc in children:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 10.0
    for agent_id, proc in children:
        try:
            proc.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    if recorder is not None:
        recorder.close()
        print(f"recorded {recorder.counts} in {args.record}", flush=True)
    if args.workdir is None:  # a temp dir of our own: gone at the end, unless asked to keep it or something failed
        if args.keep or rc != 0:
            print(f"agent configs and logs kept in {workdir}", flush=True)
        else:
            shutil.rmtree(workdir, ignore_errors=True)
    return rc


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", dest="run_scenario", metavar="NAME",
                   help="run this scenario live (name from 'dps sim list' or a YAML path)")
    p.add_argument("--seed", type=int, default=0, help="world and sensor-noise seed (default 0)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speed", type=float, default=1.0, help="scenario seconds per wall-clock second")
    g.add_argument("--fast", action="store_true", help=f"run at {FAST_SPEED:g}x")
    p.add_argument("--record", metavar="DIR", help="record truth, measurements, tracks, events and statuses here "
                   f"(JSON Lines and {MCAP_NAME}; see --record-format)")
    p.add_argument("--record-format", choices=RECORD_FORMATS, default="both",
                   help="what --record writes: JSON Lines, one MCAP file, or both (default)")
    p.add_argument("--site", help="site namespace (default: the scenario's site)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable; default without --connect: "
                        "tcp/127.0.0.1:7447, or a free port when that is taken)")
    p.add_argument("--t0", type=float, default=None, metavar="UNIX_S",
                   help="scenario start time (default: 1 s after every spawned agent reports ready)")
    p.add_argument("--ready-timeout-s", type=float, default=300.0, metavar="S",
                   help="give up (naming the slow agent, exit 1) when an agent is not ready after S seconds")
    p.add_argument("--ntp", action="append", metavar="HOST:PORT",
                   help="NTP server the spawned agents sync with (repeatable; default: none, unsynchronised)")
    p.add_argument("--truth-rate-hz", type=float, default=10.0, help="ground-truth publishing rate")
    p.add_argument("--agents", metavar="ROLES",
                   help=f"comma-separated roles to spawn (default all: {','.join(AGENT_MODULES)})")
    p.add_argument("--no-agents", action="store_true", help="publish truth only")
    p.add_argument("--agent-module", action="append", metavar="ROLE=MODULE",
                   help="run MODULE for ROLE instead of the default (repeatable)")
    p.add_argument("--exit-at-end", action="store_true",
                   help="stop when the scenario ends (default: hold the last state until stopped)")
    p.add_argument("--workdir", help="where agent configs and logs go (default: a new temp dir, removed at the end "
                   "unless --keep or a failure)")
    p.add_argument("--keep", action="store_true", help="keep the temp work dir (agent configs and logs) at the end")
    p.add_argument("--agent-id", default="sim", help="bus id of the truth publisher")
    p.add_argument("--pki", metavar="DIR", help="the site PKI (dps pki): this node and every simulated agent join the "
                   "secured router (--connect tls/HOST:PORT) with their own certificate DIR/<agent id>.crt")
    p.add_argument("--log-level", default="INFO", help="log level of the spawned agents and this node")
