"""The layout shows the architecture: layers, no import cycles, one name per module, and both
the wheel and the editable install serve ``mcsim.analytic`` and ``mcsim.validation``."""

import ast
import os
import subprocess
import sys
import zipfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FOLDERS = {"mcsim": "mcsim", "analytic": "mcsim.analytic", "validation": "mcsim.validation"}

# lowest first; a module may import its own layer and those below, never above
LAYERS = [
    (
        "foundation",
        {
            "mcsim._version",
            "mcsim.errors",
            "mcsim.status",
            "mcsim.tableaus",
            "mcsim.kinematics",
            "mcsim.hermite",
            "mcsim.io",
            "mcsim.plotting",
            "mcsim.budget",
        },
    ),
    ("case", {"mcsim.builtin_cases", "mcsim.psd", "mcsim.config", "mcsim.track", "mcsim.grid", "mcsim.applicability"}),
    (
        "model and roughness",
        {
            "mcsim.wing",
            "mcsim.runway",
            "mcsim.residual",
            "mcsim.receptance",
            "mcsim.model",
            "mcsim.channels",
            "mcsim.roughness",
            "mcsim.profiles",
            "mcsim",
        },
    ),
    ("kernels and statistics", {"mcsim.kernels", "mcsim.rk_maps", "mcsim.stats", "mcsim.crossings", "mcsim.results"}),
    ("engine and analytic", {"mcsim.engine", "mcsim.analytic"}),
    ("validation", {"mcsim.validation"}),
    ("CLI", {"mcsim.cli", "mcsim.bench", "mcsim.__main__"}),
]


def _modules():
    out = {}
    for folder, package in FOLDERS.items():
        for dirpath, _, files in os.walk(os.path.join(ROOT, folder)):
            for f in files:
                if not f.endswith(".py"):
                    continue
                rel = os.path.relpath(os.path.join(dirpath, f), os.path.join(ROOT, folder))
                parts = [package] + rel[:-3].split(os.sep)
                if parts[-1] == "__init__":
                    parts = parts[:-1]
                out[".".join(parts)] = (os.path.join(dirpath, f), f == "__init__.py")
    return out


def _imports(name, path, is_package, known):
    tree = ast.parse(open(path).read())
    found = set()
    base = name.split(".") if is_package else name.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                head = ".".join(base[: len(base) - node.level + 1])
                mod = f"{head}.{node.module}" if node.module else head
            else:
                mod = node.module
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _layer(module):
    best = None
    for k, (_, members) in enumerate(LAYERS):
        for m in members:
            if (module == m or module.startswith(m + ".")) and (best is None or len(m) > len(best[1])):
                best = (k, m)
    return best[0] if best else None


def test_every_module_has_a_layer_and_imports_only_downwards():
    mods = _modules()
    graph = {m: _imports(m, p, pkg, set(mods)) for m, (p, pkg) in mods.items()}
    unplaced = [m for m in mods if _layer(m) is None]
    assert not unplaced, f"modules without a layer: {unplaced}"
    upward = [
        (m, t) for m, ts in graph.items() for t in ts if _layer(t) > _layer(m) and not (m.startswith(t + ".") or t.startswith(m + "."))
    ]
    assert not upward, f"upward imports: {upward}"
    # no cycles: Tarjan-free check by depth-first search
    state = {}

    def visit(m, stack):
        state[m] = 1
        for t in graph[m]:
            if t.startswith(m + "."):  # a package's __init__ re-exporting its own modules
                continue
            if state.get(t) == 1:
                raise AssertionError(f"import cycle: {' -> '.join(stack + [m, t])}")
            if state.get(t) is None:
                visit(t, stack + [m])
        state[m] = 2

    for m in graph:
        if state.get(m) is None:
            visit(m, [])


def test_the_checker_sees_an_upward_import(tmp_path):
    """The layer check is not vacuous: a model module that imported the engine (relative or
    absolute, at the top or inside a function) would be read as importing a higher layer."""
    fake = tmp_path / "model.py"
    fake.write_text("from .engine import make_plan\n\ndef f():\n    import mcsim.validation.validate\n")
    found = _imports("mcsim.model", str(fake), False, set(_modules()))
    assert {"mcsim.engine", "mcsim.validation.validate"} <= found
    assert _layer("mcsim.engine") > _layer("mcsim.model")
    assert _layer("mcsim.validation.validate") > _layer("mcsim.engine.worker")


_ONCE = """
import importlib, pkgutil, sys, mcsim, mcsim.analytic, mcsim.validation
assert getattr(mcsim, "__file__", None) and mcsim.__version__, "mcsim resolved as a namespace package"
for pkg in (mcsim, mcsim.analytic, mcsim.validation):
    for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
        if not info.name.endswith("__main__"):
            importlib.import_module(info.name)
files = {}
for name, mod in list(sys.modules.items()):
    f = getattr(mod, "__file__", None)
    if f and name.split(".")[0] in ("mcsim", "analytic", "validation"):
        files.setdefault(f, []).append(name)
twice = {f: n for f, n in files.items() if len(n) > 1}
assert not twice, twice
assert not any(n.split(".")[0] in ("analytic", "validation") for n in sys.modules), "bare top-level names"
root = sys.argv[1] if len(sys.argv) > 1 else None
if root:   # every project module must come from this installation, none from elsewhere
    stray = sorted(n for f, ns in files.items() for n in ns if not f.startswith(root))
    assert not stray, f"not from {root}: {stray}"
print(mcsim.analytic.__file__)
"""


def test_installed_package_imports_each_module_once():
    out = subprocess.run([sys.executable, "-c", _ONCE], cwd="/", capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith(os.path.join("analytic", "__init__.py"))


def test_wheel_installs_analytic_and_validation_inside_mcsim(tmp_path):
    import shutil

    # build from a copy: setuptools writes build/ beside the sources, and a test writes nothing in the tree
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", "build", "*.egg-info", ".git", "__pycache__", "*.h5"))
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(src)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if build.returncode != 0 and "No matching distribution" in build.stderr:
        pytest.skip("no build backend reachable")
    assert build.returncode == 0, build.stderr
    wheel = next(p for p in tmp_path.iterdir() if p.suffix == ".whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "mcsim/analytic/pem.py" in names and "mcsim/validation/validate.py" in names
    # every source file of the tree is in the wheel, under mcsim/
    for folder, package in FOLDERS.items():
        for dirpath, _, files in os.walk(os.path.join(ROOT, folder)):
            for f in files:
                if f.endswith(".py"):
                    rel = os.path.relpath(os.path.join(dirpath, f), os.path.join(ROOT, folder))
                    assert "/".join(package.split(".") + rel.split(os.sep)) in names, (folder, rel)
    assert not any(n.startswith(("analytic/", "validation/")) for n in names)
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)], check=True, timeout=600
    )
    env = dict(os.environ, PYTHONPATH=str(target))
    out = subprocess.run([sys.executable, "-c", _ONCE, str(target)], cwd="/", env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().startswith(str(target))


_COMPILE = """
import os, sys, mcsim
from mcsim.kinematics import contact_kinematics_kernel
contact_kinematics_kernel(1.0, 2.0, 3.0, 4.0)
print(os.path.dirname(mcsim.__file__))
"""


def test_kernel_cache_goes_to_the_user_cache_not_the_package(tmp_path):
    """Numba's cache beside an installed package outlives pip's uninstall and shadows the next
    install (the README's two commands in order): it belongs in the user cache folder."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    import time

    start = time.time() - 1.0
    out = subprocess.run([sys.executable, "-c", _COMPILE], cwd="/", env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    cached = [f for _, _, fs in os.walk(tmp_path / "mcsim" / "numba") for f in fs]
    assert any(f.startswith("kinematics.contact_kinematics") and f.endswith(".nbi") for f in cached), cached
    package = out.stdout.strip()
    beside = [
        os.path.join(d, f)
        for d, _, fs in os.walk(package)
        for f in fs
        if f.endswith((".nbi", ".nbc")) and os.path.getmtime(os.path.join(d, f)) >= start
    ]
    assert not beside, beside
