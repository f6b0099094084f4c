site_name: tdrl
site_description: Model-free deep reinforcement learning, faithful to the papers
repo_name: tdrl
copyright: MIT licence, tdrl contributors
docs_dir: docs
strict: true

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

exclude_docs: |
  _tools/

hooks:
  - docs/_tools/optional_pages.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true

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
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - pymdownx.arithmatex:
      generic: true

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: info   # docstrings write math like H[π](s), which Markdown reads as a link

nav:
  - Getting started: index.md
  - Algorithms:
      - Q-iteration and Q-learning: tabular.md
      - DQN: dqn.md
      - DDPG: ddpg.md
      - TD3: td3.md
      - SAC: sac.md
      - VPG: vpg.md
      - PPO: ppo.md
      - GA-DDPG: ga_ddpg.md
  - Environments:
      - Overview: environments.md
      - PandaGrasp in detail: grasping.md
      - Your own environment: custom_envs.md
  - Guides:
      - Videos: videos.md
      - Exporting a policy: export.md
      - Sweeps: sweeps.md
      - Many seeds in one process: multiseed.md
  - Reference:
      - Command line: cli.md
      - Python API: api.md
  - Benchmarks:
      - Overview: benchmarks.md
      - DQN results: results/dqn.md
      - DDPG, TD3, SAC results: results/offpolicy.md
      - VPG and PPO results: results/pg.md
      - GA-DDPG results: results/ga_ddpg.md
  - Design: design.md
  - Contributing: contributing.md
