site_name: uavarm
site_description: >-
  Planning and control of a planar quadrotor UAV carrying a two-joint arm: feasible region,
  space-time planning with time to collision, tabular Q-learning, MPC, thrust compensation.
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  /_hooks/

theme:
  name: material
  font: false            # no web fonts: the site works offline and loads nothing from outside
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: Light mode

extra_css:
  - stylesheets/extra.css

extra:
  generator: false       # no theme credit in the footer

hooks:
  - docs/_hooks/site.py

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: warn

markdown_extensions:
  - admonition
  - attr_list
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
              - docs/_hooks/griffe_rst.py:RstToMarkdown
            docstring_style: numpy
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            show_submodules: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - concepts/index.md
      - Model and URDF variants: concepts/model.md
      - Feasible region: concepts/feasible-region.md
      - Planning and TTC: concepts/planning.md
      - Q-learning and its MDP: concepts/qlearning.md
      - MPC: concepts/mpc.md
      - Thrust compensator: concepts/compensator.md
      - Estimation: concepts/estimation.md
      - Metrics: concepts/metrics.md
      - "Deep RL: environment and DQN": concepts/deep-rl.md
      - "Studies: local pool or Ray": concepts/studies.md
  - Scenario file: scenario.md
  - Command line: cli.md
  - API reference:
      - api/index.md
  - Reports:
      - reports/index.md
