# The documentation site (`make docs` builds it offline into site/; .ci/run builds it with --strict).
# MkDocs + Material + mkdocstrings: the docs are Markdown already (docs/*.md render unchanged), the
# API reference is generated from the package's docstrings at build time (docs/scripts/gen_ref.py
# walks src/exotherm, so a module that moves moves in the reference), and Material's search index
# is built into the site (lunr in the browser: no server, no network).  Why not Sphinx + MyST:
# docs/index.md says.
site_name: exotherm
site_description: Safe RL and safe control of an open-loop-unstable exothermic CSTR
docs_dir: docs
site_dir: site
# relative links between pages, so site/ opens from the disk (file://) as well as from a server
use_directory_urls: false
strict: false  # `mkdocs build --strict` in make docs / .ci/run

exclude_docs: |
  scripts/
  tutorials/*.py

validation:
  nav:
    omitted_files: info
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: info

theme:
  name: material
  font: false  # no web fonts fetched from a CDN: the system's fonts
  features:
    - navigation.sections
    - navigation.indexes
    - search.highlight
    - content.code.copy

# The offline plugin's web-worker shim for file:// (search), served from the site instead of a CDN:
# the plugin adds its CDN copy only when no polyfill named iframe-worker is given.
extra:
  polyfills:
    - assets/iframe-worker/shim.js

plugins:
  - search
  # the search index inlined into the pages, so that search works from file:// too (no server)
  - offline
  - gen-files:
      scripts:
        - docs/scripts/gen_ref.py
        - docs/scripts/gen_results.py
        - docs/scripts/gen_readme.py
  - literate-nav:
      nav_file: SUMMARY.md
  - mkdocs-jupyter:
      include: ["tutorials/*.ipynb"]
      execute: false  # executed before the build by docs/scripts/tutorials.py (make docs)
      include_source: true
      ignore_h1_titles: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_submodules: false
            show_if_no_docstring: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true

hooks:
  - docs/scripts/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight

nav:
  - Home: index.md
  - README: readme.md
  - Tutorials:
      - tutorials/index.md
      - 1. The reactor: tutorials/t1_reactor.ipynb
      - 2. Training and evaluating: tutorials/t2_training.ipynb
      - 3. The optimum: tutorials/t3_optimum.ipynb
      - 4. Safety filter and shield: tutorials/t4_safety.ipynb
      - 5. Your own controller: tutorials/t5_own_controller.ipynb
  - Guides:
      - Model and task choices: model.md
      - Algorithms: algorithms.md
      - Evaluation and reports: evaluation.md
      - The exact optimum: oracle.md
      - NMPC and the safety filter: control.md
      - Findings: findings.md
      - Cross-validation with OmniSafe: validation.md
      - Sweeps on Ray: scaling.md
  - Results: results.md
  - API reference: reference/
