site_name: flockzoo
site_description: >-
  Multi-robot flocking for reinforcement learning research: PettingZoo and TorchRL
  environments, a DDPG pipeline, scripted baselines and evaluation.
docs_dir: docs
# Build: pip install -e ".[docs]" && mkdocs build --strict   (serve: mkdocs serve)

# Checkpoints (and replay buffers) are not site content, and docs/runs keeps none: shipped
# policies live in the package (flockzoo/pretrained, loaded as pretrained:NAME). Run folders'
# CSV, JSON, Markdown and PNG files stay, so pages can link to them.
exclude_docs: |
  *.pt
  runs/**/buffer/
  runs/**/tensorboard/
# The run folders' tables (runs/**/table.md, best.md, ...) are pages of their own, reached
# from the results, not part of the navigation.
not_in_nav: |
  runs/**

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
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

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Environment card: environment.md
  - Scenarios: scenarios.md
  - Navigation field: navigation-field.md
  - Training guide: training.md
  - Pretrained policies: pretrained.md
  - Results: results.md
  - Baselines and evaluation: baselines.md
  - Benchmark: benchmark.md
  - Performance: performance.md
  - Distributed: distributed.md
  - BenchMARL: benchmarl.md
  - Use with other libraries: other-libraries.md
  - API reference:
      - Overview: api/index.md
      - Package and configuration: api/flockzoo.md
      - Scenarios and geometry: api/scenarios.md
      - Batched core, task, metrics: api/core.md
      - Environments: api/envs.md
      - Models: api/models.md
      - Training: api/training.md
      - Baselines: api/baselines.md
      - Evaluation: api/evaluation.md
      - Benchmark: api/bench.md
      - Export, rendering, charts, pretrained: api/export-render.md
      - Integrations (BenchMARL): api/integrations.md
