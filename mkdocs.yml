site_name: ptsmc_jax
site_description: Predefined-time sliding mode control with emotional neural networks, in JAX
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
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
  - Reproducing the paper: reproduction.md
  - Equations to functions: equations.md
  - Departures from the print: departures.md
  - Defaults and their reasons: defaults.md
  - Settling-time sweeps: sweeps.md
  - Gain tuning: tuning.md
  - Benchmarks: benchmarks.md
  - API:
      - Predefined-time law and elementary functions: api/law.md
      - Plants, friction, references: api/plants.md
      - Surfaces, reaching laws, controllers: api/controllers.md
      - Approximators and adaptive laws: api/approximators.md
      - Closed loop, simulate, metrics: api/simulate.md
