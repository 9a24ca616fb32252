# The documentation site: `make docs` (strict: any warning fails the build).
# MkDocs + Material + mkdocstrings[python] + markdown-exec: the pages are already Markdown,
# mkdocstrings renders the API reference from the docstrings (griffe reads the source
# without importing numba), and markdown-exec runs the tutorials' code at build time.
site_name: ehakit
site_description: Simulation, observer-based control and analysis of electro-hydrostatic actuators
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false
repo_url: ""
exclude_docs: |
  hooks/

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - search.highlight
    - content.code.copy
  palette:
    scheme: default

hooks:
  - docs/hooks/api_reference.py

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - markdown-exec
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/hooks/sphinx_roles.py
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true
            show_if_no_docstring: false

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The paper and the model:
      - The model: model.md
      - Stability analysis: analysis.md
      - The rigs the paper's evidence allows: evidence.md
      - Calibration and the twin of the paper's rig: calibration.md
  - The main job:
      - Reproducing the paper: reproduce.md
      - Reading the report: reading-the-report.md
  - Tutorials:
      - Your own controller: tutorials/own-controller.md
      - A Monte Carlo study: tutorials/monte-carlo.md
      - Identifying your rig: tutorials/identification.md
      - The runtime against the virtual rig: tutorials/runtime.md
      - The Gymnasium environment: tutorials/gymnasium.md
  - Guides:
      - Writing a controller: controllers.md
      - Studies: studies.md
      - Tuning: tuning.md
      - Identification: identification.md
      - Running on a rig: runtime.md
      - The command line: cli.md
      - The rig protocol: protocol.md
      - Reinforcement learning: rl.md
  - Measured results:
      - Results on the default rig: results.md
      - More controllers (ADRC, oracle): comparison.md
      - Tuned gains: tuning-summary.md
      - Benchmarks: benchmarks.md
  - Reliability promises: reliability.md
  - Contributors:
      - Architecture: architecture.md
      - Contributing: contributing.md
  - API reference:
      - reference/index.md
      - ehakit.params: reference/params.md
      - ehakit.study: reference/study.md
      - ehakit.tuning: reference/tuning.md
      - ehakit.analysis: reference/analysis.md
      - ehakit.calibration: reference/calibration.md
      - ehakit.ident: reference/ident.md
      - ehakit.evidence: reference/evidence.md
      - ehakit.runtime: reference/runtime.md
      - ehakit.envs: reference/envs.md
  - Changelog: changelog.md
