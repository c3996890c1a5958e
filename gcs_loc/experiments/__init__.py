"""Monte Carlo experiments that reproduce the paper's comparisons (Figs. 10–14, Tables 2–3).

``gcs-loc experiment NAME [--runs N] [--out DIR] [--engine local|ray] [--workers N] [--address A]``

* :mod:`.base` — the experiment interface, run tasks and their seeds;
* :mod:`.lockstep` — the service's estimator, predictor and planner flown against the simulator
  stepped in lockstep, in process (no UDP);
* :mod:`.baselines` — the static-geometry baseline in the spirit of the paper's ref. [30];
* :mod:`.engines` — ``local`` (process pool) and ``ray`` engines, resumable through :mod:`.store`;
* :mod:`.report` — CSVs, plots with 95 % bands, markdown tables and ``summary.json``;
* :mod:`.definitions` — the named, versioned experiments (``get_experiment(name)``);
* :mod:`.runner` — ``run_experiment``: tasks → engine → store → outputs.

Submodules are imported on use (torch, matplotlib and ray are heavy).
"""
