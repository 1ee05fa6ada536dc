# The documentation site: `make docs` (mkdocs build --strict) writes it to site/.
# Everything it needs is installed with the dev extra; the build reads nothing from the network.
site_name: mbrl_gym
site_description: Learn dynamics models of DeepMind Control tasks and plan with them by model-predictive control
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  font: false # no Google Fonts download: the system's fonts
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

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # The docstrings document related parameters together ("action_low, action_high: ...")
              # and take types from the signatures; griffe would warn about both.
              warn_unknown_params: false
              warn_missing_types: false
              returns_multiple_items: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Getting started:
      - Installation: installation.md
      - Quickstart: quickstart.md
      - Concepts: concepts.md
  - Components:
      - Environments: envs.md
      - Data: data.md
      - Models: models.md
      - Planning: planning.md
      - Evaluation: evaluation.md
      - Agents: agents.md
      - Wrappers: wrappers.md
  - Guides:
      - Examples: examples.md
      - Adding a task: adding-a-task.md
      - TorchRL: torchrl.md
      - Experiments: experiments.md
      - FAQ: faq.md
  - Reference:
      - Command line: cli.md
      - Architecture: architecture.md
  - Results:
      - Results: results.md
      - Results data: results-data/README.md
      - Benchmarks: benchmarks.md
