"""The package's layers, read from the source: every import goes down, no cycles, and
the maths loads no I/O library."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "exoctl"

#: a package may import itself and packages of a lower rank, never one of its own rank
RANKS = {"core": 0, "wire": 1, "config": 2, "engine": 3, "record": 3, "remote": 3, "sim": 3, "runtime": 4, "app": 5}
IO_LIBRARIES = ("can", "zenoh", "mcap", "matplotlib", "cantools", "cryptography", "aiohttp", "socket")


def modules() -> dict[str, Path]:
    out = {}
    for p in sorted(SRC.rglob("*.py")):
        parts = p.relative_to(SRC.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    for p in sorted((ROOT / "firmware_sim").glob("*.py")):
        out["firmware_sim" + ("" if p.stem == "__init__" else "." + p.stem)] = p
    return out


def imports_of(name: str, path: Path) -> set[str]:
    """Every module (of ours or not) that `name` imports, at any depth of its code."""
    tree = ast.parse(path.read_text())
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
    return found


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {m: {i for i in imports_of(m, p) if i in mods and i != m} for m, p in mods.items()}


def layer(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] == "firmware_sim":
        return "firmware_sim"
    return parts[1] if len(parts) > 1 and parts[1] in RANKS else None


def test_every_import_goes_down_the_layers() -> None:
    wrong = []
    for m, deps in graph().items():
        lm = layer(m)
        for d in deps:
            ld = layer(d)
            if ld is None or ld == lm:
                continue
            if lm == "firmware_sim":
                ok = ld != "app"  # the emulator stands on the library, never on the applications
            elif ld == "firmware_sim":
                ok = False  # the library never needs the emulator
            else:
                ok = lm is not None and RANKS[ld] < RANKS[lm]
            if not ok:
                wrong.append(f"{m} ({lm}) imports {d} ({ld})")
    assert not wrong, "\n".join(sorted(wrong))


def test_no_module_imports_itself_back() -> None:
    g = graph()
    cycles = []
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for d in sorted(g[m]):
            if d.startswith(m + ".") or m.startswith(d + "."):
                continue  # a package and its own modules
            if state.get(d) == 1:
                cycles.append(" → ".join(stack[stack.index(d) :] + [d]) if d in stack else f"{m} → {d}")
            elif d not in state:
                visit(d, stack + [d])
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m, [m])
    assert not cycles, "\n".join(cycles)


def test_the_maths_pulls_in_no_io_library() -> None:
    code = (
        "import sys, exoctl.core, pkgutil, importlib\n"
        "for m in pkgutil.iter_modules(exoctl.core.__path__): importlib.import_module('exoctl.core.' + m.name)\n"
        f"print(','.join(sorted(n for n in {IO_LIBRARIES!r} if n in sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"exoctl.core loaded {out}"


def test_the_graph_sees_the_imports_it_judges() -> None:
    g = graph()
    assert "exoctl.core.spec" in g["exoctl.wire.protocol"]
    assert "exoctl.engine.robot" in g["exoctl.runtime.daemon"] and "exoctl.engine.cycle" in g["exoctl.engine.robot"]
    assert len(g) > 40


def test_the_operators_commands_load_neither_numpy_nor_python_can() -> None:
    """`exoctl status / set / estop` start in what the computer beside the leg leaves them
    (vcan-vm, one CPU, a walking rig: 20-34 s for a CLI that loaded both; measured). A
    command that talks to the daemon needs its config and Zenoh, not the maths' arrays or the bus."""
    code = (
        "import sys, exoctl.app.cli, exoctl.app.operator\n"
        "from exoctl.config.settings import load_config\n"
        f"load_config({str(ROOT / 'config' / 'exo.toml')!r})\n"
        "print(','.join(n for n in ('numpy', 'can', 'matplotlib', 'mcap') if n in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"the CLI's command path loaded {out}"
