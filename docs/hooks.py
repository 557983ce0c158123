"""mkdocs hook: the site's files are the repository's own, at their repository paths.

The pages (README.md, docs/*.md, sweeps/README.md, ...) link to each other and to sweep files,
figures and sources by relative paths that work on GitHub; serving every file at its repository
path makes the same links work on the site, and ``mkdocs build --strict`` checks all of them.
``docs/tutorial.py`` (jupytext's percent format) also becomes the page ``docs/tutorial.md``.
"""
from __future__ import annotations

from pathlib import Path

import jupytext
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]
SERVED = ("README.md", "CHANGELOG.md", "docs/*.md", "docs/*.py", "sweeps/README.md", "sweeps/*.yaml",
          "benchmarks/README.md", "benchmarks/lab/README.md", "benchmarks/*.py", "benchmarks/*.sh",
          "benchmarks/lab/*.py", "benchmarks/figures/*.json", "results/README.md", "results/reference/*",
          "omnijax/**/*.py")


def on_files(files: Files, config) -> Files:
    docs_dir = Path(config["docs_dir"]).resolve()
    kept = [f for f in files if not Path(f.abs_src_path or "").resolve().is_relative_to(docs_dir)]
    out = Files(kept)  # the theme's and plugins' files
    for pattern in SERVED:
        for path in sorted(ROOT.glob(pattern)):
            if path.is_file() and "__pycache__" not in path.parts:
                out.append(File.generated(config, path.relative_to(ROOT).as_posix(), abs_src_path=str(path)))
    notebook = jupytext.read(ROOT / "docs" / "tutorial.py")
    out.append(File.generated(config, "docs/tutorial.md", content=jupytext.writes(notebook, fmt="md")))
    return out
