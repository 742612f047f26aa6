"""The papers' experiments rerun in the simulator (`harvest experiment NAME`).

One module per experiment, each with `run(options) -> Outcome` and `plot(outcome, path)`:
`stereo_error` (rose paper, Tables 1-7), `baselines` (rose paper, Table 8), `multicam`
(multi-camera paper, Monte Carlo), `litchi` (litchi paper). `common` holds the shared
tables, files, statistics and the parallel map.
"""

EXPERIMENTS: dict[str, str] = {
    "stereo-error": "sim.experiments.stereo_error",
    "baselines": "sim.experiments.baselines",
    "multicam": "sim.experiments.multicam",
    "litchi": "sim.experiments.litchi",
}
