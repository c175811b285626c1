site_name: fjrun
site_description: Reproduce, check and extend tracking-control experiments on flexible-joint manipulators
docs_dir: docs

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Home: index.md
  - Using fjrun:
      - Reproducing Jia (2023): reproduction.md
      - Multi-joint arms: multijoint.md
      - Baseline controllers: baselines.md
      - Implementation effects: implementation.md
      - Tuning and stress testing: tuning.md
      - Leaderboard: leaderboard.md
      - Reliability: reliability.md
      - Performance: performance.md
  - Reference:
      - Equations: equations.md
      - Rigid-body dynamics: dynamics.md
      - Extending fjrun: extending.md
      - Testing: testing.md
      - Python API: api.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/hooks/sphinx_roles.py:SphinxRoles
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_if_no_docstring: true
            members_order: source
            heading_level: 2
            merge_init_into_class: true

validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
  omitted_files: warn
