# The documentation site: the user guide (docs/*.md) and the API reference (docs/api/),
# built by `make docs` (mkdocs build --strict: every warning, a broken link or a page left
# out of the nav fails the build).  How to add a page: docs/docs.md.
site_name: ftoc
site_description: >-
  Finite-time output control for robot manipulators with time-varying output constraints
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  /_griffe/

theme:
  name: material
  font: false            # no web fonts fetched from outside: the system's fonts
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
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            members_order: source
            heading_level: 2
            extensions:
              - docs/_griffe/ftoc_docstrings.py:FtocDocstrings

validation:
  omitted_files: warn    # a page must be in the nav below
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - User guide:
      - Reproducing the paper: reproduction.md
      - Reproduction tables: reproduction_tables.md
      - Decisions on the paper's gaps: decisions.md
      - Scenarios: scenarios.md
      - Studies: studies.md
      - Robustness of the paper's claims: robustness.md
      - Tuning: design-tuning.md
      - URDF robots and the Panda: panda.md
      - Your own loop (SteppingController): stepping.md
      - Digital controllers and Section V: digital.md
      - "From simulation to the robot: generated C": realtime.md
      - "Implementability: chatter, effort, envelopes": metrics.md
      - Integrators: integrators.md
      - Reliability: reliability.md
      - The paper's analysis, computed: analysis.md
      - Performance: performance.md
      - Design: design.md
      - Writing the docs: docs.md
  - API reference:
      - api/index.md
      - simulate and scenarios: api/simulate.md
      - Result: api/result.md
      - SteppingController: api/stepping.md
      - Studies: api/studies.md
      - Tuning: api/tuning.md
      - Analysis: api/analysis.md
      - Code generation: api/codegen.md
