site_name: brl-torchrl
site_description: Bayesian reinforcement learning on TorchRL
docs_dir: docs
site_dir: build/site   # build/ is git-ignored
theme:
  name: readthedocs
nav:
  - Guide:
      - Overview: index.md
      - Environments: envs.md
      - Domains and reference numbers: domains.md
      - Planning: planning.md
      - Classical Bayesian RL: classical.md
      - variBAD and RL²: varibad.md
      - Continuous control: continuous.md
      - BOReL (offline meta-RL): borel.md
      - PEARL: pearl.md
      - ProMP and E-MAML: gradient_meta.md
      - Scaling out: scaling.md
      - Benchmarks: benchmarks.md
      - Reliability: reliability.md
  - API reference:
      - Overview: api/index.md
      - brl_torchrl.planning: api/planning.md
      - brl_torchrl.posteriors: api/posteriors.md
      - brl_torchrl.priors: api/priors.md
      - brl_torchrl.beliefs: api/beliefs.md
      - brl_torchrl.policies: api/policies.md
      - brl_torchrl.losses: api/losses.md
      - brl_torchrl.modules: api/modules.md
      - brl_torchrl.transforms: api/transforms.md
      - brl_torchrl.scaling: api/scaling.md
      - brl_torchrl.data: api/data.md
      - brl_envs: api/brl_envs.md
      - brl_envs.domains: api/brl_envs_domains.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
validation:   # every problem a reader would hit is a warning, so `--strict` fails on it
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # `brl_torchrl` is found under the repository root; `brl_envs` is the `envs/` folder,
          # installed under that name (pip install -e .), and griffe finds it through the
          # editable install's path mapping.
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              ignore_init_summary: true
              # The docstrings document several parameters on one line ("a, b: ..."), which
              # griffe cannot match to the signature; type hints are not required either.
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            filters: ["!^_"]   # no private names, no module dunders
            show_root_heading: false
            show_submodules: false
            members_order: source
            merge_init_into_class: true
            separate_signature: false
            show_signature_annotations: false
            heading_level: 2
