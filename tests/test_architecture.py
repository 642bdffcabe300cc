"""The layout's import rules (ARCHITECTURE.md): who may import whom, and no import circles.

Every module of ``common``, ``agents`` and ``fusion_server`` is parsed (``ast``, nothing is imported); every
``import``/``from ... import`` counts, at module level or inside a function (a lazy import is still a
dependency), and so does a literal module name given to ``importlib.import_module``.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "agents", "fusion_server")

#: Interfaces the simulator may use: each agent's source/IO and plugin protocols (``interface``), its sensor model
#: (the calibration format: camera model, array geometry, drive model) and its processing for tools that bring
#: their own data (``offline``). Everything else of an agent is internal.
INTERFACES = {
    "agents.vision": ("agents.vision.interface", "agents.vision.omnicam"),
    "agents.acoustic": ("agents.acoustic.interface", "agents.acoustic.array", "agents.acoustic.offline"),
    "agents.robot": ("agents.robot.interface", "agents.robot.drive", "agents.robot.head.sphere",
                     "agents.robot.head.camera", "agents.robot.head.drive", "agents.robot.offline"),
}
#: What the robot reuses of the other agents: the vision agent's image code for its own camera (same camera
#: model and blobs), and the acoustic agent's speaker identification for voice verification.
ROBOT_USES = ("agents.vision.omnicam", "agents.vision.blobs", "agents.vision.coverage", "agents.acoustic.speaker")

#: importer prefix -> prefixes it may import (its own package is always allowed). Most specific prefix wins.
RULES: dict[str, tuple[str, ...]] = {
    "common": ("common",),
    "fusion_server": ("common", "fusion_server"),
    "agents.plugins": ("common",),
    "agents.vision": ("common", "agents.plugins"),
    "agents.acoustic": ("common", "agents.plugins"),
    "agents.robot": ("common", "agents.plugins", *ROBOT_USES),
    "agents.sim": ("common", "agents.plugins", "fusion_server", *(m for v in INTERFACES.values() for m in v)),
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[module_name(path)] = path
    return out


def imports_of(name: str, path: Path) -> set[str]:
    """Project modules (or packages) that module ``name`` imports, absolute names."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = name.split(".")
                base = base if is_pkg else base[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)  # "from pkg import module"
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            out.add(node.args[0].value)
    return {m for m in out if m.split(".")[0] in PACKAGES}


def resolve(target: str, modules: dict[str, Path]) -> str | None:
    """The project module a dotted import name refers to ("from a.b import name" -> a.b), or None."""
    while target and target not in modules:
        target = target.rpartition(".")[0]
    return target or None


def _allowed(importer: str, target: str) -> bool:
    rule = max((p for p in RULES if importer == p or importer.startswith(p + ".")), key=len, default=None)
    if rule is None:
        return True  # packages without a rule (agents/__init__) import nothing of the project
    allowed = (rule, *RULES[rule])
    return any(target == p or target.startswith(p + ".") for p in allowed)


def graph() -> dict[str, set[str]]:
    modules = project_modules()
    g: dict[str, set[str]] = defaultdict(set)
    for name, path in modules.items():
        for imp in imports_of(name, path):
            target = resolve(imp, modules)
            if target is not None and target != name and not name.startswith(target + "."):
                g[name].add(target)  # (a module's own package __init__ is not an edge)
    return g


def test_every_import_follows_the_layering_rules():
    bad = sorted(f"{a} imports {b}" for a, targets in graph().items() for b in targets if not _allowed(a, b))
    assert not bad, "forbidden imports (ARCHITECTURE.md):\n  " + "\n  ".join(bad)


def test_importing_an_agent_loads_no_part_of_the_simulator():
    """The real thing, not the parse: a fresh interpreter imports every agent's process and CLI modules."""
    import subprocess
    import sys

    mods = ["agents.vision.main", "agents.vision.cli", "agents.acoustic.main", "agents.acoustic.cli",
            "agents.robot.main", "agents.robot.cli", "fusion_server.service", "fusion_server.monitor.server"]
    code = (f"import sys\nfor m in {mods!r}: __import__(m)\n"
            "print(sorted(m for m in sys.modules if m.startswith('agents.sim')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]", r.stdout


def test_no_import_circles():
    g = graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:  # Tarjan's strongly connected components (iterative enough for this size)
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(project_modules()):
        if v not in index:
            strong(v)
    assert not cycles, "import circles:\n  " + "\n  ".join(" <-> ".join(c) for c in cycles)


def test_the_checker_sees_what_it_must():
    """The checker itself: a forbidden lazy import, a relative import and an importlib call are all found."""
    import tempfile

    src = (
        "import os\n"
        "from . import sibling\n"
        "def f():\n"
        "    from agents.sim.world import World\n"
        "    import importlib\n"
        "    importlib.import_module('fusion_server.score')\n"
    )
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "mod.py"
        p.write_text(src)
        found = imports_of("agents.vision.mod", p)
    assert {"agents.sim.world", "agents.sim.world.World", "agents.vision.sibling", "fusion_server.score"} <= found
    assert not _allowed("agents.vision.main", "agents.sim.world")
    assert not _allowed("common.node", "fusion_server.score")
    assert _allowed("agents.sim.runner", "agents.vision.omnicam")
    assert not _allowed("agents.sim.runner", "agents.vision.detect")
    assert _allowed("agents.robot.recognition", "agents.vision.blobs")
    assert not _allowed("agents.sim.robot_cli", "agents.robot.planner")
