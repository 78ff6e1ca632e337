# The documentation site: `.venv/bin/mkdocs serve` (http://127.0.0.1:8000) or
# `.venv/bin/mkdocs build --strict` (what test.sh runs; a broken link or a missing page fails it).
site_name: lbds
site_description: The legged-robot motion-blur benchmark
docs_dir: docs
strict: true
exclude_docs: |
  examples/
  hooks/
hooks:
  - docs/hooks/api_paths.py
watch: [schemas, acquire, dataset, tools]  # mkdocs serve: docstrings too
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [build/docs-api]
          options:
            docstring_style: google
            # some docstrings document several parameters in one line ("a, b: ...")
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Status: status.md
  - Set up and run: setup.md
  - Command line: commands.md
  - Recordings:
      - Recording format: recording-format.md
      - Acquisition and the recorder: acquisition.md
      - Adaptive exposure: adaptive-exposure.md
      - Import: import.md
      - The virtual rig: virtual-rig.md
  - Processing:
      - Calibration: calibration.md
      - Synchronisation: sync.md
      - Export: export.md
      - Splits (HDF5): splits.md
  - Benchmark:
      - lbds bench: benchmark.md
      - The thesis's tables reproduced: reproduction.md
      - Viewer and Foxglove: viewer.md
  - Design:
      - Architecture: architecture.md
      - Layout: layout.md
      - Choices the thesis leaves open: choices.md
      - lbds and the thesis: thesis.md
      - Measured figures: bench/index.md
  - API reference:
      - lbds.schemas: api/schemas.md
      - lbds.acquire: api/acquire.md
      - lbds.dataset: api/dataset.md
      - lbds.tools: api/tools.md
