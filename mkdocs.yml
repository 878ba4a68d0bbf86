site_name: rbmtransfer
site_description: Automatically mapped transfer between RL tasks via three-way RBMs, in JAX
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  *.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
# docs/hooks.py makes the generated parts at build time: the results and performance tables
# from experiments/results/*.json (through experiments/tables.py), the figures, and the CLI
# reference from the command's parser.
hooks:
  - docs/hooks.py
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # The docstrings' Args lines continue 2 spaces deeper than Google style's 4 and
            # name some arguments in pairs (`target, target_params: ...`). griffe's Google
            # parser reads them as meant but warns about each, so its warnings are off.
            docstring_options:
              warnings: false
            extensions:
              - docs/griffe_doctests.py
            show_source: false
            members_order: source
            heading_level: 2
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Tutorials:
      - Your own environment: tutorials/own-environment.md
      - gymnax and gymnasium: tutorials/gymnax-gymnasium.md
      - A seed sweep: tutorials/seed-sweep.md
      - A cluster run: tutorials/cluster.md
  - Results:
      - results/index.md
      - External checks: results/validation.md
      - Figures 3 and 4: results/figures-3-4.md
      - The learned correspondence: results/learned-correspondence.md
      - The transfer matrix: results/matrix.md
      - Figures 5 and 6: results/robustness.md
  - Performance: performance.md
  - Design notes: design.md
  - CLI reference: cli.md
  - API reference:
      - api/index.md
      - rbmtransfer.tasks: api/tasks.md
      - rbmtransfer.rbm: api/rbm.md
      - rbmtransfer.rl: api/rl.md
      - rbmtransfer.transfer: api/transfer.md
      - rbmtransfer.align: api/align.md
      - rbmtransfer.guard: api/guard.md
      - rbmtransfer.baselines: api/baselines.md
      - rbmtransfer.sweep: api/sweep.md
      - rbmtransfer.stats: api/stats.md
      - rbmtransfer.metrics: api/metrics.md
      - rbmtransfer.io: api/io.md
      - rbmtransfer.mapping: api/mapping.md
