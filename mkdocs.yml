# The documentation site: mkdocs build --strict (from the repository root; pip install -e ".[docs]").
# Tables of measured results are snippets that docs/gen_results.py writes from benchmarks/results/.
site_name: trolley-env
site_description: >-
  A PyBullet Gymnasium environment, the paper's MPC + DT-CLF + CBF controller and PPO inside a safety shield
  for two robots carrying a queue of nested luggage trolleys.
docs_dir: docs

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      primary: indigo
      toggle: {icon: material/brightness-4, name: Light mode}

# Snippets, the generator and its table modules are sources, not pages.
exclude_docs: |
  results/
  *.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

watch:
  - trolley_env
  - baselines
  - agents
  - configs
  - benchmarks/results

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The environment:
      - Spaces, reward, episode end: environment.md
      - Physics and planning: physics.md
      - Scenarios: scenarios.md
      - Configuration reference: configuration.md
  - Reference controller: reference-controller.md
  - Safety shield: safety-shield.md
  - Training PPO: training-ppo.md
  - Real robots: real-robots.md
  - Recording runs: recording.md
  - Robustness and sweeps: robustness.md
  - Benchmarks and results: benchmarks.md
  - Reproducibility: reproducibility.md
  - Architecture: architecture.md
  - Design notes: design.md
  - API reference:
      - api/index.md
      - Environment core: api/env.md
      - Planning: api/planning.md
      - Safety filter: api/safety.md
      - Backends: api/backends.md
      - Real robots: api/real.md
      - Evaluation: api/evaluation.md
      - Sweeps: api/sweep.md
      - Reference controller: api/baselines.md
      - PPO agents: api/agents.md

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
  - pymdownx.snippets:
      # "results/x.md" from docs/, "configs/x.yaml" from the repository root; a missing file fails the build
      base_path: [docs, .]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - griffe_sphinx  # the "#:" comments that document config fields and constants
            docstring_style: google
            docstring_options:
              # a few docstrings document two parameters on one line ("v_cmd, w_cmd: ..."); render them as written
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: false
            show_symbol_type_heading: true
            show_symbol_type_toc: true
