# The documentation site: the pages of docs/ and an API reference generated from the docstrings.
#   pip install -c constraints.txt -e '.[docs]' && mkdocs build --strict    (writes site/)
site_name: EditMP
site_description: GAN-based editable movement primitives for the UR5, with certified post-processing
docs_dir: docs
site_dir: site
theme: mkdocs
nav:
  - Home: index.md
  - Scenes: scenes.md
  - Tasks: tasks.md
  - Architecture: architecture.md
  - "plan()": plan.md
  - URScript: urscript.md
  - Training: training.md
  - Learning: learning.md
  - Editing: editing.md
  - Tables: tables.md
  - Scaling out: cluster.md
  - World: world.md
  - Benchmarks: benchmarks.md
  - Design notes: design_notes.md
  - API:
      - safety: api/safety.md
      - postproc: api/postproc.md
      - editmp: api/editmp.md
markdown_extensions:
  - tables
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
            docstring_options:
              # the docstrings give shapes and units in words; types are in the signatures where annotated
              warn_missing_types: false
            show_submodules: true
            show_source: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2
