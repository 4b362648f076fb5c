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

# the layers are the package's folders, lowest first: a module imports its own layer and those
# below, never above; a module outside these folders has no layer and fails the test
LAYERS = ["support", "case", "model", "roughness", "kernels", "ensemble", "engine", "analytic", "validation", "cli"]
FACADE = "mcsim"  # re-exports the public names; nothing inside the package imports it
TOP_FILES = {"__init__.py", "__main__.py"}  # the only files directly in mcsim/


def _modules(root=ROOT):
    """``{module: (path, is_package)}`` of every source file of the package's folders under ``root``."""
    out = {}
    for folder, package in FOLDERS.items():
        for dirpath, _, files in os.walk(os.path.join(root, folder)):
            for f in files:
                if not f.endswith(".py"):
                    continue
                rel = os.path.relpath(os.path.join(dirpath, f), os.path.join(root, folder))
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
        resolved = set()
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                resolved.add(t)
        # "from .. import kernels" imports the module mcsim.kernels, not the package above it
        found |= {t for t in resolved if not any(u.startswith(t + ".") for u in resolved)}
    return found


def _layer(module, modules):
    """The rank of ``module``'s layer (its folder), or None where it has none."""
    parts = module.split(".")
    if module == FACADE:
        return len(LAYERS)
    if module == "mcsim.__main__":
        return len(LAYERS) + 1
    if len(parts) < 2 or parts[1] not in LAYERS:
        return None
    folder = ".".join(parts[:2])
    if folder not in modules or not modules[folder][1]:  # a module file directly in mcsim/, named like a layer
        return None
    return LAYERS.index(parts[1])


def check_layers(root=ROOT) -> dict:
    """What breaks the layering under ``root``: modules without a layer, upward imports, imports
    of the facade from inside, and import cycles."""
    mods = _modules(root)
    graph = {m: _imports(m, p, pkg, set(mods)) for m, (p, pkg) in mods.items()}
    found = {"unplaced": sorted(m for m in mods if _layer(m, mods) is None)}
    stray = sorted(f for f in os.listdir(os.path.join(root, "mcsim")) if f.endswith(".py") and f not in TOP_FILES)
    found["unplaced"] += [f"mcsim/{f}" for f in stray if f"mcsim.{f[:-3]}" not in found["unplaced"]]
    placed = {m for m in mods if _layer(m, mods) is not None}
    found["upward"] = sorted(
        (m, t)
        for m in placed
        for t in graph[m]
        if t in placed and _layer(t, mods) > _layer(m, mods) and not (m.startswith(t + ".") or t.startswith(m + "."))
    )
    found["facade"] = sorted(m for m in mods if m != FACADE and FACADE in graph[m])
    cycles = []
    state: dict = {}

    def visit(m, stack):
        state[m] = 1
        for t in sorted(graph[m]):
            if t.startswith(m + "."):  # a package's __init__ re-exporting its own modules
                continue
            if state.get(t) == 1:
                cycles.append(" -> ".join(stack + [m, t]))
            elif state.get(t) is None:
                visit(t, stack + [m])
        state[m] = 2

    for m in sorted(graph):
        if state.get(m) is None:
            visit(m, [])
    found["cycles"] = cycles
    return found


def test_every_module_sits_in_a_layer_folder_and_imports_only_downwards():
    found = check_layers()
    assert not any(found.values()), found


def test_the_checker_sees_a_stray_module_an_upward_import_and_a_facade_import(tmp_path):
    """The layer check is not vacuous: in a copy of the tree, a module directly in mcsim/, a
    folder that is no layer, a model module importing the engine (relative, inside a function)
    and one importing the facade are each reported."""
    import shutil

    for folder in FOLDERS:
        shutil.copytree(os.path.join(ROOT, folder), tmp_path / folder, ignore=shutil.ignore_patterns("__pycache__"))
    assert not any(check_layers(str(tmp_path)).values())
    (tmp_path / "mcsim" / "stray.py").write_text("x = 1\n")
    (tmp_path / "mcsim" / "extras").mkdir()
    (tmp_path / "mcsim" / "extras" / "__init__.py").write_text("")
    (tmp_path / "mcsim" / "model" / "upward.py").write_text("def f():\n    from ..engine import make_plan\n")
    (tmp_path / "mcsim" / "case" / "facade.py").write_text("from mcsim import build_model\n")
    found = check_layers(str(tmp_path))
    assert "mcsim.stray" in found["unplaced"] and "mcsim.extras" in found["unplaced"], found
    assert ("mcsim.model.upward", "mcsim.engine") in found["upward"], found
    assert found["facade"] == ["mcsim.case.facade"], found


def test_the_layer_list_names_every_folder_and_the_architecture_document_shows_it():
    """A layer folder without a place in the order, or a document whose layer table differs,
    fails here."""
    folders = sorted(
        d for d in os.listdir(os.path.join(ROOT, "mcsim")) if os.path.isdir(os.path.join(ROOT, "mcsim", d)) and d != "__pycache__"
    )
    assert sorted(set(folders) | {"analytic", "validation"}) == sorted(LAYERS)
    doc = open(os.path.join(ROOT, "docs", "architecture.md")).read()
    rows = [line.split("|")[1].strip().strip("`").rstrip("/") for line in doc.splitlines() if line.startswith("| `")]
    assert rows == LAYERS, rows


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
from mcsim.case.kinematics import contact_kinematics_kernel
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


def test_a_changed_kernel_source_gets_a_fresh_cache_folder(tmp_path):
    """Numba's cache index pickles the named tuples a kernel takes: an index of renamed ones
    fails to unpickle (it does not recompile), so every version of the kernel sources caches in
    its own folder; a change elsewhere keeps the folder (and the compiled kernels)."""
    import shutil

    from mcsim.support.kernel_cache import kernel_source_digest

    copy = tmp_path / "mcsim"
    shutil.copytree(os.path.join(ROOT, "mcsim"), copy, ignore=shutil.ignore_patterns("__pycache__"))
    digest = kernel_source_digest(str(copy))
    assert digest == kernel_source_digest()
    commands = copy / "cli" / "commands.py"
    commands.write_text(commands.read_text() + "\n# a change that compiles no kernel\n")
    assert kernel_source_digest(str(copy)) == digest
    inputs = copy / "kernels" / "inputs.py"
    inputs.write_text(inputs.read_text().replace("class RoadTraces(NamedTuple)", "class Traces(NamedTuple)"))
    assert kernel_source_digest(str(copy)) != digest


@pytest.mark.parametrize("setting", ["a regular file", "a read-only folder"])
def test_an_unusable_cache_setting_never_puts_the_cache_into_the_package(tmp_path, setting):
    """NUMBA_CACHE_DIR naming a regular file (or a folder that cannot be written): Numba would
    fall back to the package's __pycache__; the cache goes to the temporary folder instead."""
    import time

    target = tmp_path / "cache"
    if setting == "a regular file":
        target.write_text("not a folder")
    else:
        target.mkdir()
        target.chmod(0o500)
        if os.access(target, os.W_OK):  # root writes anywhere: the case cannot be made here
            pytest.skip("a read-only folder is writable by this user")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(target), TMPDIR=str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    start = time.time() - 1.0
    out = subprocess.run([sys.executable, "-c", _COMPILE], cwd="/", env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    package = out.stdout.strip()
    beside = [
        os.path.join(d, f)
        for d, _, fs in os.walk(package)
        for f in fs
        if f.endswith((".nbi", ".nbc")) and os.path.getmtime(os.path.join(d, f)) >= start
    ]
    assert not beside, beside
    cached = [f for _, _, fs in os.walk(tmp_path / "tmp") for f in fs]
    assert any(f.startswith("kinematics.contact_kinematics") for f in cached), cached


_HEAVY = ("scipy.stats", "scipy.integrate", "scipy.interpolate", "scipy.optimize", "scipy.sparse.linalg", "matplotlib")


def test_a_command_starts_without_the_packages_only_some_paths_need():
    """Every command imports the CLI and the validation module; these scipy packages and
    matplotlib cost it 0.3-0.6 s (measured with ``python -X importtime``) and serve only some
    paths (tabulated PSDs, fits, large models, figures), so they are imported where used."""
    code = "import sys, mcsim.cli.commands, mcsim.validation.validate; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], cwd="/", capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    loaded = set(out.stdout.split())
    assert not [m for m in _HEAVY if m in loaded], [m for m in _HEAVY if m in loaded]
