"""Experiments: many runs at once (`tdrl sweep`, on Ray Tune) and honest statistics over them
(`tdrl report`, with rliable's IQM and stratified bootstrap confidence intervals).

    DIR/
      sweep.json        what was asked (algorithm, envs, grid, seeds, fixed fields) and every
                        trial's fully resolved config; `tdrl sweep --resume DIR` reads it
      runs/<trial>/     one ordinary tdrl run dir per trial (config.yaml, metrics.csv,
                        checkpoints/, TensorBoard events) plus trial.json (grid point, status)
      tune/             Ray Tune's experiment state, what `Tuner.restore` needs

`tdrl eval`, `tdrl plot` and `tdrl train --resume` work on each DIR/runs/<trial>.
"""

from tdrl.experiments.grouping import RunGroup, group_runs

__all__ = ["RunGroup", "group_runs"]
