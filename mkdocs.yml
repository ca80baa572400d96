site_name: eal
site_description: Embodied active learning for object detection under navigation and annotation budgets
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
not_in_nav: |
  /results-cpu/**
  /bags/**
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The method: method.md
  - Guides:
      - Environments: environments.md
      - The initial detector: detector.md
      - Sweeps and reports: experiments.md
      - AI2-THOR: thor.md
      - Replay datasets: replay-format.md
      - "From your robot's bag": robot-bags.md
      - The paper's presets on a GPU: gpu.md
  - Results:
      - At a glance: results.md
      - "On the CPU: the paper's protocol": results-cpu.md
      - "On the CPU: the adaptations": results-adaptations.md
      - How they were made: results-provenance.md
  - Differences from the paper: differences.md
  - Benchmarks: benchmarks.md
  - Design: design.md
  - Development: development.md
  - API reference:
      - eal: reference/eal.md
      - Native kernels: reference/native.md
      - Detector: reference/detector.md
      - Experiments: reference/experiments.md
      - Robot data: reference/robot.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [python]
          options:
            show_source: false
            docstring_style: google
            members_order: source
            # The docstrings document several parameters on one line ("x, y: ..."), as
            # rliable and numpy do; griffe's Google parser would flag each such line.
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
