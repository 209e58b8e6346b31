# The documentation site: `mkdocs build` writes it to build/site/, `mkdocs serve` previews it at
# http://127.0.0.1:8000 (pip install -e '.[test]' installs the tools). tests/test_docs_build.py
# builds it with --strict (every warning an error). It builds offline: no plugin fetches
# anything (no social cards, no web fonts), and the API pages are read from the source by
# mkdocstrings (griffe, static analysis: nothing is imported).
site_name: jaxfdi
site_description: A pure-JAX batch simulator for detecting, isolating and tolerating blocked actuators in a planar robot arm.
docs_dir: docs
site_dir: build/site       # build/ is git-ignored
use_directory_urls: false   # pages as guide.html: the site also reads from the file system

theme:
  name: material
  font: false               # no Google Fonts: the system fonts, nothing fetched
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: light mode}

hooks:
  - docs/hooks.py           # the home page is README.md; figures of sweeps/ and experiments/ come along

exclude_docs: |
  hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_if_no_docstring: false
            show_source: false
            show_root_heading: true
            show_submodules: true
            members_order: source
            heading_level: 2
            merge_init_into_class: true
            show_signature_annotations: false
            separate_signature: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Guide:
      - Using jaxfdi: guide.md
      - The model: model.md
      - Metrics: metrics.md
      - Kinematics: kinematics.md
      - The supervisor: supervisor.md
      - The coupled rigid-body arm: rigid.md
      - Sensors, the gripper, section 5: section5.md
      - Residual generators: residuals.md
      - Tuning the gains: tuning.md
      - Parameter sweeps: sweeps.md
      - Recordings of a real arm: recordings.md
      - Speed, devices, many hosts: devices.md
      - Where the time goes: performance.md
      - The command line: cli.md
      - Architecture: architecture.md
  - API reference:
      - jaxfdi: reference/index.md
      - jaxfdi.core: reference/core.md
      - jaxfdi.dynamics: reference/dynamics.md
      - jaxfdi.kinematics: reference/kinematics.md
      - jaxfdi.sim: reference/sim.md
      - jaxfdi.residuals: reference/residuals.md
      - jaxfdi.sensitivity: reference/sensitivity.md
      - jaxfdi.identify: reference/identify.md
      - jaxfdi.tuning: reference/tuning.md
      - jaxfdi.sweep: reference/sweep.md
      - jaxfdi.plants: reference/plants.md
      - jaxfdi.steps: reference/steps.md
      - jaxfdi.io: reference/io.md
      - jaxfdi.data: reference/data.md
      - jaxfdi.report: reference/report.md
      - jaxfdi.seeds: reference/seeds.md
      - jaxfdi.batching: reference/batching.md
      - jaxfdi.fusion: reference/fusion.md
      - jaxfdi.fastmath: reference/fastmath.md
      - jaxfdi.cores: reference/cores.md
      - jaxfdi.compilecache: reference/compilecache.md
      - jaxfdi.viz: reference/viz.md
      - jaxfdi.cli: reference/cli.md
  - Changes: changelog.md
