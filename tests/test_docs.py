"""The docs' examples run, and the API reference builds.

Every ```python block of README.md and docs/*.md runs here, the blocks of one file in order in one
namespace (a later block uses what an earlier one made), in a temporary folder whose
``runs/train/model.npz`` is a small trained surrogate (the path the docs name for the output of
``servo-pendulum train``). Markers, an HTML comment on the line before a block:

- ``<!-- docs-test: skip REASON -->``: not run; pytest reports the block skipped with REASON.
- ``<!-- docs-test: setup CODE -->``: CODE runs first (made-up data standing for a reader's own).
"""

from __future__ import annotations

import re
import sys
import textwrap
import warnings
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# An optional marker comment right before the fence, then the fence (possibly indented in a list).
_BLOCK = re.compile(
    r"(?:<!--\s*docs-test:\s*(?P<kind>skip|setup)\b(?P<arg>.*?)-->[ \t]*\n)?"
    r"^(?P<indent>[ \t]*)```python[ \t]*\n(?P<code>.*?)^(?P=indent)```",
    re.S | re.M,
)


@dataclass
class Block:
    path: Path
    line: int
    code: str
    setup: str = ""
    skip: str | None = None

    @property
    def id(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def blocks(path: Path) -> list[Block]:
    text = path.read_text()
    out = []
    for m in _BLOCK.finditer(text):
        line = text.count("\n", 0, m.start("indent")) + 1
        block = Block(path, line, textwrap.dedent(m["code"]))
        if m["kind"] == "skip":
            block.skip = m["arg"].strip() or "marked skip"
        elif m["kind"] == "setup":
            block.setup = textwrap.dedent(m["arg"].strip("\n"))
        out.append(block)
    return out


ALL_BLOCKS = [b for path in DOC_FILES for b in blocks(path)]


def test_the_docs_have_examples():
    # A broken fence pattern would otherwise let every example go untested.
    assert len(ALL_BLOCKS) >= 15
    assert sum(b.skip is not None for b in ALL_BLOCKS) <= 6, "keep skips few"


@pytest.fixture(scope="module")
def docs_folder(tmp_path_factory, surrogate_model):
    folder = tmp_path_factory.mktemp("docs")
    (folder / "runs" / "train").mkdir(parents=True)
    surrogate_model.save(folder / "runs" / "train" / "model.npz")
    return folder


# Per file: the namespace and how many of its blocks have run into it.
_namespaces: dict[Path, tuple[int, dict]] = {}


def _run(block: Block, namespace: dict) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the examples' own warnings (e.g. falls in collect_wide) are expected
        if block.setup:
            exec(compile(block.setup, f"{block.id} (setup)", "exec"), namespace)  # noqa: S102
        # Padded so that a traceback names the line of the Markdown file.
        padded = "\n" * block.line + block.code
        exec(compile(padded, str(block.path.relative_to(ROOT)), "exec"), namespace)  # noqa: S102


@pytest.mark.parametrize("block", ALL_BLOCKS, ids=lambda b: b.id)
def test_example(block: Block, docs_folder, monkeypatch):
    if block.skip is not None:
        pytest.skip(f"{block.id}: {block.skip}")
    monkeypatch.chdir(docs_folder)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(docs_folder / "minari"))  # not the user's ~/.minari
    file_blocks = [b for b in ALL_BLOCKS if b.path == block.path]
    index = file_blocks.index(block)
    done, namespace = _namespaces.get(block.path, (0, {"__name__": "__docs__"}))
    # Run alone (pytest -k), a block first gets the earlier blocks of its file run.
    for earlier in file_blocks[done:index]:
        if earlier.skip is None:
            _run(earlier, namespace)
    _namespaces[block.path] = (index + 1, namespace)
    _run(block, namespace)


def api_modules() -> list[str]:
    """Every public module of the package as it installs (servo_pendulum.envs from envs/, ...): the
    editable install's import hook hides the mapped folders from pdoc's own walk."""
    names = ["servo_pendulum", "servo_pendulum.envs", "servo_pendulum.identify"]
    folders = {
        "servo_pendulum": ROOT / "python" / "servo_pendulum",
        "servo_pendulum.envs": ROOT / "envs",
        "servo_pendulum.identify": ROOT / "identify",
    }
    for package, folder in folders.items():
        names += [f"{package}.{f.stem}" for f in sorted(folder.glob("*.py")) if not f.stem.startswith("_")]
    return names


def build_api_reference(out: Path) -> list[str]:
    """Write the HTML reference into ``out``; returns pdoc's warnings."""
    import pdoc
    import pdoc.extract

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # A package's spec already adds the submodules it names in __all__: give the rest only once.
        specs: list[str] = []
        covered: set[str] = set()
        for name in api_modules():
            if name not in covered:
                specs.append(name)
                covered.update(pdoc.extract.walk_specs([name]))
        pdoc.pdoc(*specs, output_directory=out)
    return [str(w.message) for w in caught if "pdoc" in w.filename]


def test_api_reference_builds(tmp_path, monkeypatch):
    """pdoc builds the reference from the docstrings without a warning (a docstring it cannot
    parse, a link it cannot resolve, a module it cannot import)."""
    pytest.importorskip("pdoc", reason="pdoc is in the test extra")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    problems = build_api_reference(tmp_path)
    assert problems == []
    for name in api_modules():
        assert (tmp_path / (name.replace(".", "/") + ".html")).exists(), name


if __name__ == "__main__":  # python tests/test_docs.py DIR: the API reference into DIR (default docs/api)
    out = Path(sys.argv[1] if len(sys.argv) > 1 else ROOT / "docs" / "api")
    for problem in build_api_reference(out):
        print("warning:", problem, file=sys.stderr)
    print(f"wrote {out}/index.html")
