site_name: ptsmc_jax
site_description: Predefined-time sliding mode control with emotional neural networks, in JAX
strict: true
# Pages as page.html, not page/index.html: the built site then also works opened from disk
# (file://), where a link to a folder shows a folder listing instead of its index.html.
use_directory_urls: false
theme:
  name: material
  # System fonts: no request to Google Fonts, so the site is complete offline and from disk.
  font: false
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
# KaTeX is served with the site (docs/javascripts/katex/, from the katex npm package): the
# equations render offline, behind a firewall and from disk, with no CDN.
extra_javascript:
  - javascripts/katex/katex.min.js
  - javascripts/katex/contrib/auto-render.min.js
  - javascripts/katex-init.js
extra_css:
  - javascripts/katex/katex.min.css
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_root_heading: true
            show_source: false
            members_order: source
            docstring_style: google
            show_signature_annotations: false
            heading_level: 3
nav:
  - Home: index.md
  - Theory: theory.md
  - Reproducing the paper: reproduction.md
  - Equations to functions: equations.md
  - Departures from the print: departures.md
  - Defaults and their reasons: defaults.md
  - Settling-time sweeps: sweeps.md
  - Robustness: robustness.md
  - Numerics of a discontinuous controller: numerics.md
  - Worst-case search: worst_case.md
  - Gain tuning: tuning.md
  - Predefined-time laws compared: families.md
  - Manipulators: manipulators.md
  - Benchmarks: benchmarks.md
  - API:
      - Predefined-time law and elementary functions: api/law.md
      - Plants, friction, references: api/plants.md
      - Surfaces, reaching laws, controllers: api/controllers.md
      - Approximators and adaptive laws: api/approximators.md
      - Closed loop, simulate, metrics: api/simulate.md
      - Worst-case search: api/search.md
