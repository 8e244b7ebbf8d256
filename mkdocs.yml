site_name: jaxtissue
site_description: Delay- and noise-driven protein patterns in a mobile epithelium, in JAX
docs_dir: docs
site_dir: site

theme:
  name: material
  # No web fonts: the site reads the same offline.
  font: false
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    primary: teal

# Sources of generated pages and the gallery's script are not pages themselves.
exclude_docs: |
  *.py
  benchmarks/
  gallery/*.json

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include: ["notebooks/*.ipynb"]
      include_source: true
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # The docstrings document related arguments together ("t1, dt: ..."), which
            # Google style has no syntax for; the text is rendered as written.
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 2
            filters: ["!^_"]
            show_signature_annotations: false
            separate_signature: true

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The model: model.md
  - Engines:
      - Delay solver and Hopf analysis: dde.md
      - Exact delayed SSA: ssa.md
      - Slow-scale SSA: slow-scale.md
      - Tissue mechanics: tissue.md
      - The coupled tissue: coupled.md
  - Spectra, phases, order parameters: analysis.md
  - Where the paper's phenomena live: phenomena.md
  - Gallery: gallery.md
  - Running bigger: scaling.md
  - Benchmarks: benchmarks.md
  - The command line: cli.md
  # Filled by docs/hooks.py with every notebook of notebooks/.
  - Notebooks: []
  - API reference:
      - jaxtissue: api/index.md
      - jaxtissue.dde: api/dde.md
      - jaxtissue.ssa: api/ssa.md
      - jaxtissue.tissue: api/tissue.md
      - jaxtissue.coupled: api/coupled.md
      - jaxtissue.fit: api/fit.md
      - Workflows, drivers, files: api/workflows.md
  - Development: development.md
  - Changelog: changelog.md
