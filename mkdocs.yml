site_name: jaxslam
site_description: Differentiable, batched SLAM filters in JAX
repo_name: jaxslam
docs_dir: docs
exclude_docs: |
  hooks.py
  docstring_lists.py
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - toc.follow

hooks:
  - docs/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            extensions:
              - docs/docstring_lists.py:DocstringLists
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            merge_init_into_class: true
            filters: ["!^_"]

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The filter protocol: protocol.md
  - Filters:
      - filters/index.md
      - EKF-SLAM: filters/ekf.md
      - EIF-SLAM: filters/eif.md
      - D-SLAM: filters/dslam.md
      - Relative and dual map: filters/relative-map.md
      - FastSLAM: filters/fastslam.md
      - MH-FastSLAM: filters/mh-fastslam.md
      - RB-PHD-SLAM: filters/rbphd.md
  - Models: models.md
  - Data format: data-format.md
  - Scenarios and data sets: datasets.md
  - Command line: cli.md
  - Monte-Carlo runner: monte-carlo.md
  - Tuning: tuning.md
  - Results:
      - results/index.md
      - EKF-SLAM consistency: results/consistency.md
      - Convergence theorems: results/theorems.md
      - Data association: results/association.md
      - FastSLAM consistency: results/fastslam_consistency.md
      - Noise tuning: results/tuning.md
      - RB-PHD-SLAM comparison: results/rbphd_comparison.md
      - PHD-SLAM 3.0 benchmark: results/phdslam3.md
      - Speed and scaling: results/bench_scaling.md
  - API reference:
      - api/index.md
      - Types, linear algebra, validation: api/core.md
      - Models: api/models.md
      - Simulation: api/sim.md
      - Filters: api/filters.md
      - Particles: api/particles.md
      - Association: api/association.md
      - Analysis: api/analysis.md
      - Tuning: api/tuning.md
      - Datasets: api/datasets.md
      - NumPy references: api/baselines.md
      - Runner, files, command line: api/runner.md
