"""The README and the docs stand alone and stay true: "Where things are" names every module of
every layer folder and nothing that is not there, every doc is listed, the Status fits a screen,
and nothing points outside the repository."""

import os
import re
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FOLDER_BULLET = re.compile(r"^- `((?:mcsim/[a-z_]+|analytic|validation)/)`")


def _section(text: str, heading: str) -> str:
    start = text.index(heading)
    nxt = text.find("\n## ", start + len(heading))
    return text[start : nxt if nxt > 0 else len(text)]


def _bullets(section: str) -> list:
    """``[(first backticked path, the bullet's whole text)]``."""
    out = []
    for line in section.splitlines():
        if line.startswith("- `"):
            out.append([line[3 : line.index("`", 3)], line])
        elif line.startswith("  ") and out:
            out[-1][1] += " " + line.strip()
    return [tuple(b) for b in out]


def _modules(folder: str) -> set:
    path = os.path.join(ROOT, folder)
    return {f[:-3] for f in os.listdir(path) if f.endswith(".py") and f != "__init__.py"}


def test_where_things_are_names_every_module_and_nothing_else():
    readme = open(os.path.join(ROOT, "README.md")).read()
    bullets = _bullets(_section(readme, "## Where things are"))
    folders = {}
    for path, text in bullets:
        if FOLDER_BULLET.match(f"- `{path}`"):
            listed = set(re.findall(r"`([a-z_]+)`", text.split("—", 1)[1]))
            folders[path] = listed
        else:
            assert os.path.exists(os.path.join(ROOT, path.rstrip("/"))), f"README lists {path}, which does not exist"
    layers = [f"mcsim/{d}/" for d in os.listdir(os.path.join(ROOT, "mcsim")) if os.path.isdir(os.path.join(ROOT, "mcsim", d))]
    expected = {f for f in layers if not f.endswith("__pycache__/")} | {"analytic/", "validation/"}
    assert set(folders) == expected, sorted(set(folders) ^ expected)
    for folder, listed in folders.items():
        modules = _modules(folder)
        assert listed >= modules, f"{folder}: README misses {sorted(modules - listed)}"
        assert listed <= modules, f"{folder}: README names {sorted(listed - modules)}, which are not there"
    docs = {f"docs/{f}" for f in os.listdir(os.path.join(ROOT, "docs")) if f.endswith(".md")}
    assert docs <= {p for p, _ in bullets}, f"README misses {sorted(docs - {p for p, _ in bullets})}"


def test_the_status_fits_a_screen():
    readme = open(os.path.join(ROOT, "README.md")).read()
    status = readme[readme.index("**Status**") : readme.index("\n## ", readme.index("**Status**"))]
    lines = status.strip().splitlines()
    assert len(lines) <= 24, len(lines)
    assert max(len(x) for x in lines) <= 100


def _tracked_text_files():
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:  # not a git checkout (an unpacked source tree): every file then
        files = [
            os.path.relpath(os.path.join(d, f), ROOT) for d, _, fs in os.walk(ROOT) for f in fs if ".venv" not in d and ".git" not in d
        ]
    else:
        files = out.stdout.split()
    for f in files:
        if f.endswith((".py", ".md", ".toml", ".txt", ".cfg")) or f in (".ci/run", ".gitignore"):
            yield f


def test_nothing_points_outside_the_repository():
    """The conventions live in docs/conventions.md; the paper is cited by its title."""
    outside = ("shared" + "/", "SPEC" + " section", "SPEC" + " §", "SPEC" + ".md")
    found = []
    for f in _tracked_text_files():
        text = open(os.path.join(ROOT, f), errors="replace").read()
        found += [f"{f}: {word}" for word in outside if word in text]
    assert not found, found
