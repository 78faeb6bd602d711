site_name: mocaprec
site_description: Streaming real-time motion recognition with temporal-spatial keyspaces
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/hooks.py
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Use:
      - Commands: commands.md
      - CLI reference: cli.md
      - Live service: live.md
      - The board: board.md
      - Trust: trust.md
      - Python: python.md
  - Reference:
      - Wire format: wire-format.md
      - The 16-joint model and space codes: model.md
      - The method: method.md
      - API: api.md
  - Measured:
      - Results: results.md
      - Speed: speed.md
      - Large libraries: scale.md
      - Known limits and caps: limits.md
  - Project:
      - Layout: layout.md
      - Data and credits: data.md
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
exclude_docs: |
  hooks.py
