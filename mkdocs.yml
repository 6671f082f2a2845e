# The user guide: `mkdocs build --strict` (HTML in site/); figures are drawn at build time by
# docs/hooks.py; tests/test_guide.py builds it strictly and runs every python block.
site_name: bearingrs user guide
site_description: Bearing rigidity, bearing persistence and bearing-based formation control
docs_dir: docs
site_dir: site
theme:
  name: mkdocs
  highlightjs: true
  hljs_languages:
    - python
    - bash
nav:
  - Home: index.md
  - Concepts: concepts.md
  - Verdicts and evidence: verdicts.md
  - Simulation: simulation.md
  - The conjecture is false: conjecture.md
  - Large formations: large.md
  - Leaders and localization: leaders.md
  - The digraph atlas: atlas.md
  - Installing: install.md
hooks:
  - docs/hooks.py
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
