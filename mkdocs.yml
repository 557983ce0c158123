site_name: omnijax
site_description: Batched simulation, control and robustness analysis of omniorientational (tilt-rotor) drones in JAX
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 3
            docstring_style: sphinx
            show_signature_annotations: true
            separate_signature: true
            members_order: source
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
# Pages are the repository's own files at their repository paths (docs/hooks.py), so a relative link
# that works on GitHub works here, and --strict checks every one of them.
nav:
  - Home: README.md
  - Getting started: docs/getting-started.md
  - Tutorial: docs/tutorial.md
  - User guide:
      - Sweep files: sweeps/README.md
      - The paper's readings: docs/paper.md
      - The UIF and its certificates: docs/uif.md
      - Margin and searches: docs/searches.md
      - Sensitivity: docs/sensitivity.md
      - The Monte Carlo showcase: docs/montecarlo.md
      - Allocation, feasibility, full attitude: docs/airframes.md
      - The quaternion attitude: docs/SO3.md
      - Independent checks: docs/verification.md
  - Developer guide:
      - Extending: docs/EXTENDING.md
      - Architecture: docs/ARCHITECTURE.md
      - Performance: docs/performance.md
      - Benchmarks: benchmarks/README.md
      - Benchmark lab: benchmarks/lab/README.md
  - API reference: docs/api.md
  - Changelog: CHANGELOG.md
