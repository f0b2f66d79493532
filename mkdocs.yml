site_name: atm4d
site_description: Safe 4D trajectories for many UAVs (Vitale et al., JIRS 2022) as a distributed system
docs_dir: docs
# build/ is ignored by git; the hook lays the API layout out there too
site_dir: build/site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy

markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences

hooks:
  - docs/_hooks/api_layout.py
  # the command-line, parameter and scenario reference pages, generated from the code
  - docs/_hooks/reference.py

exclude_docs: |
  /_hooks/

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          # the package-dir layout of `atm4d`, laid out by docs/_hooks/api_layout.py
          paths: [build/api]
          options:
            docstring_style: numpy
            show_source: false
            members_order: source
            show_root_heading: false
            heading_level: 3

# appended verbatim to reproduction.md by `atm4d reproduce report`
not_in_nav: |
  /reproduction-beyond.md

nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - How-to:
      - Write a scenario: howto-scenario.md
      - Plan against a real district: howto-district.md
      - Run on several hosts: howto-hosts.md
      - Deploy securely: howto-secure.md
      - Inject faults: howto-faults.md
      - Reproduce the paper: howto-reproduce.md
      - Run a study: study.md
      - "Reproduction report (Section 6)": reproduction.md
      - Measure performance: performance.md
  - Reference:
      - Command line: cli.md
      - Parameters: parameters.md
      - Scenario file format: scenario-format.md
      - Packaged scenarios: scenarios.md
      - Plan file format: plan-format.md
      - Wire protocol: protocol.md
      - Python API: python-api.md
      - API: api.md
  - Explanation:
      - The method: method.md
      - Architecture: architecture.md
      - Closed-loop tracking: closed-loop.md
      - "One plan per optimum: the tie-break": tie-break.md
      - Obstacles and geofences: obstacles.md
      - Live service: live.md
      - Security: security.md
      - Decisions:
          - decisions/index.md
          - "Distributed Dodecahedron: one UAV's solve":
              - "The fast formulation against the literal Eq. 17/18": decisions/fast-formulation.md
              - "The obstacle-free bound before the turn": decisions/obstacle-free-bound-before-turn.md
              - "SCIP's fast heuristics on one UAV's models": decisions/fast-heuristics-single.md
              - "The face probes without strong branching": decisions/probes-without-strong-branching.md
              - "Directional reach supports": decisions/directional-reach-supports.md
              - "The face probe from an NLP plan": decisions/nlp-face-probe.md
              - "The NLP rescue for the Dodecahedron (spheres at the circumradius)": decisions/dodecahedron-nlp-rescue.md
              - "The NLP probe's round goes on": decisions/resume-round.md
              - "The eager model on the second core, at sigma_x0.2": decisions/eager-second-core.md
              - "The tangent-plane MILP as a bound before each round": decisions/tangent-milp-bound.md
              - "Outer approximation until every cone holds (Kelley's loop)": decisions/outer-approximation-loop.md
              - "A tangent-plane face probe with a convex completion": decisions/tangent-face-probe.md
              - "Rounds as an ascending search at fixed arrival": decisions/ascending-rounds.md
              - "Raising the bound first by root-node refutations": decisions/root-refutations.md
              - "The face probe as an ascending search over fixed-arrival restrictions": decisions/ascending-face-probe.md
              - "Distance-to-go rows on the arrival binaries": decisions/distance-to-go-rows.md
              - "Log-encoded face binaries": decisions/log-encoded-faces.md
              - "The efficacy setting on the Dodecahedron's rounds and probes too": decisions/efficacy-on-dodecahedron.md
              - "Rounds and probes only for arrivals before the probe's plan": decisions/rounds-before-probe-plan.md
              - "A second, wider face probe": decisions/wider-face-probe.md
              - "A neighbourhood probe from the probe's own plan": decisions/neighbourhood-probe.md
              - "Node limits on the face probes": decisions/probe-node-limits.md
              - "One branch-and-cut instead of constraint-generation rounds": decisions/branch-and-cut.md
              - "Speculative solves on the broadcast commits": decisions/speculative-solves.md
              - "The face probe before each constraint-generation round": decisions/face-probe.md
              - "Convex probes and NLP incumbents on the live workload's slow solves; model reuse": decisions/live-slow-solves.md
              - "face_selection=\"select\" (one binary per face, sum z = 1)": decisions/face-selection-select.md
              - "A reachability screen through the committed regions": decisions/reachability-screen.md
              - "The convex-hull formulation of each separation disjunction": decisions/convex-hull-disjunction.md
              - "A second stage among the plans of the optimal arrival (tie-break)": decisions/tie-break.md
          - "Distributed Optimum: the exact spheres":
              - "The exact-sphere proofs with SCIP's nonlinear cuts strengthened by efficacy": decisions/sphere-cuts-efficacy.md
              - "The exact-sphere NLP with the states as variables": decisions/lifted-nlp.md
              - "The NLP from rest at the horizon's end": decisions/nlp-from-rest.md
              - "The NLP first after an unproven relaxation": decisions/unproven-nlp.md
              - "A larger share for the Optimum's relaxation (RELAX_SHARE 0.7)": decisions/relax-share.md
              - "The NLP at the obstacle-free arrival, before the relaxation": decisions/nlp-at-free-arrival.md
              - "Adaptive refinement of the spheres": decisions/adaptive-sphere-refinement.md
              - "SCIP's nonlinear-handler settings on the exact-sphere proofs": decisions/nonlinear-handler-settings.md
              - "A shorter cap on the local NLP (NLP_CAP_S)": decisions/nlp-cap.md
              - "Other relaxations and sphere rows for the Optimum": decisions/optimum-relaxation-alternatives.md
          - "Centralized: joint solves":
              - "Pair bounds for the Centralized Dodecahedron": decisions/pair-bounds-centralized.md
              - "SCIP's heuristics off in warm-started joint rounds": decisions/joint-heuristics-off.md
              - "Centralized, warm-started: the Distributed chain as the incumbent": decisions/centralized-warm-start.md
              - "Centralized incumbents by Distributed solves (repair and order search)": decisions/centralized-incumbents.md
          - "Solver, settings and process":
              - "SCIP emphasis, heuristic, branching and cone settings on the first fast models": decisions/early-scip-settings.md
              - "One solve thread per process": decisions/one-solve-thread.md
              - "Solves bounded by the solver's work, and one default formulation": decisions/work-budget.md
              - "Gurobi as a reference for the solver's share of the tail": decisions/gurobi-reference.md
              - "The control balls as second-order cones": decisions/soc-cones.md
              - "SCIP's branching and node-selection settings on the rounds": decisions/branching-settings.md
              - "HiGHS as the solver": decisions/highs-solver.md
              - "Two SCIP random seeds racing on the two cores": decisions/seed-race.md
              - "SCIP's concurrent solve": decisions/concurrent-solve.md
              - "Cutting planes at the root only": decisions/root-cuts.md
              - "Other LP and propagation settings on the rounds": decisions/lp-propagation-settings.md
              - "Two formulations racing on the two cores": decisions/formulations-race.md
              - "The eager model as the race partner": decisions/eager-race-partner.md
          - "Measurements that decided no lever":
              - "Where a realtime Dodecahedron turn's time goes": decisions/turn-time-breakdown.md
              - "Centralized: where the 8-UAV target fails": decisions/centralized-target-failure.md
              - "Answers by a 1 s deadline": decisions/one-step-deadline.md
              - "Centralized, cold (the central workload)": decisions/centralized-cold.md
