# The reference docs: mkdocs build --strict (pip install -e '.[docs]'). The README is the
# home page and the API reference is made from the docstrings (docs/hooks/pages.py).
site_name: mpq
site_description: On-line Q-learning with the Moving Prototypes tree approximator
docs_dir: docs
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/pages.py
nav:
  - Home: index.md
  - Install: install.md
  - Design: design.md
  - Decisions: decisions.md
  - Figures: figures/README.md
  - Speed: benchmarks.md
  - API reference: reference.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            # the docstrings are prose with ``code``, not Google or NumPy sections
            docstring_style: null
            show_root_heading: false
            show_source: false
            members_order: source
            filters: ["!^_"]
