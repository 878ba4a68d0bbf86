"""mkdocs hooks (`hooks:` in mkdocs.yml): the generated parts of the pages, made at build time.

- `on_files`: the result figures under `experiments/results/` join the site as virtual files
  (`results/figures/...`), so the pages show the committed PNGs without copies in `docs/`.
- `on_page_markdown`: every `<!-- generated: NAME ARGS -->` line of a page is replaced by
  its content (`docs/generate.py`: tables from the committed JSON through
  `experiments/tables.py`, the CLI reference from the parser).

Nothing is written into `docs/`, so no generated page can be out of date or committed.
"""
from __future__ import annotations

import importlib.util
import pathlib

from mkdocs.structure.files import File

_spec = importlib.util.spec_from_file_location(
    "_rbmtransfer_docs_generate", pathlib.Path(__file__).with_name("generate.py"))
generate = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(generate)


def on_files(files, config):
    for uri, path in generate.figures().items():
        files.append(File.generated(config, uri, abs_src_path=str(path)))
    return files


def on_page_markdown(markdown, page, config, files):
    return generate.expand(markdown)
