# The docs site (make docs: mkdocs build --strict into site/). Every page under docs/ is in nav
# (tests/test_docs.py checks it); the API reference is read from src/ by mkdocstrings, statically.
site_name: dmzoo
site_description: DM-LRN (Decoder Modulation for Indoor Depth Completion) as a PyTorch Lightning model zoo
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - attr_list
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
          paths: [src]
          options:
            docstring_style: google
            # dmzoo's Args sections name several parameters on one line ("rgb, depth: ...") and
            # leave types to the signature.
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: false
            members_order: source
            filters: ["!^_"]

nav:
  - Home: index.md
  - Install: install.md
  - Quick starts: quickstart.md
  - Using dmzoo:
      - Training and configs: training.md
      - Datasets and your data: datasets.md
      - Cameras and recorders: cameras.md
      - Inference and runtimes: inference.md
      - Export: export.md
  - Models: models.md
  - Reproducing the paper: reproducing.md
  - Several GPUs and nodes: cluster.md
  - Design: design.md
  - Privacy: privacy.md
  - Benchmarks: benchmarks.md
  - Development: development.md
  - API reference:
      - dmzoo.reference: api/reference.md
      - dmzoo.models: api/models.md
      - dmzoo.module: api/module.md
      - dmzoo.inference: api/inference.md
      - dmzoo.runtimes: api/runtimes.md
      - dmzoo.frames: api/frames.md
      - dmzoo.export: api/export.md
      - dmzoo.data: api/data.md
      - dmzoo.data.layouts: api/layouts.md
      - dmzoo.data.emulation: api/emulation.md
      - dmzoo.losses: api/losses.md
      - dmzoo.metrics: api/metrics.md
      - dmzoo.callbacks: api/callbacks.md
      - dmzoo.distributed: api/distributed.md
      - dmzoo.precision: api/precision.md
      - dmzoo.cli: api/cli.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
