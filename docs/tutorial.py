# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Tutorial: a robustness study from Python
#
# Which airframe, Hedral or Tilt-Hedral, keeps tracking when its mass, inertia and motor speeds are not what
# the controller believes, and how much does a higher robust gain help? This tutorial answers it end to end:
# a sweep written as a Python dict, its rows grouped by their labels, one plot, and the replay of the worst
# draw with its time series.
#
# It opens as a notebook (`jupytext --to notebook docs/tutorial.py`, or Jupyter with jupytext installed) and
# runs as a script: `python docs/tutorial.py`. Two environment variables: `OMNIJAX_TUTORIAL_OUT`, the folder
# it writes into (default `results/tutorial`), and `OMNIJAX_TUTORIAL_SMALL=1`, a tiny study of Hedral alone
# (the test suite runs it so). The full study takes a few minutes on a 2-core CPU, most of it compiling.

# %%
import os
from pathlib import Path

import omnijax  # import omnijax before jax: it gives XLA one CPU device per core

OUT = Path(os.environ.get("OMNIJAX_TUTORIAL_OUT", "results/tutorial"))
SMALL = os.environ.get("OMNIJAX_TUTORIAL_SMALL") == "1"
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## 1. The study
#
# A sweep is the mapping of a sweep file (see the sweep files page for every key). The grid crosses two
# airframes, the nominal plant against one with +5 % mass, +20 % inertia and 4-10 % BLDC speed errors (each
# draw samples its own), and two scales κ of the SMC's robust gain. Every draw of a cell is one Monte Carlo
# sample; draw *i* uses the same random key in every cell, so cells compare draw by draw.

# %%
study = {
    "name": "tutorial",
    "seed": 0,
    "draws": 8 if SMALL else 64,
    "chunk": 4 if SMALL else 32,
    "sim": {"duration": 1.0 if SMALL else 10.0, "dt": 2.0e-3, "eval_start": 0.5 if SMALL else 2.0},
    "grid": {
        "config": ["hedral"] if SMALL else ["hedral", "tilt_hedral"],
        "controller": ["smc"],
        "maneuver": ["m3"],
        "kappa": [1.0, 10.0],
        "perturbations": [[], ["mass", "inertia", "bldc_error"]],
    },
}
omnijax.validate(study)  # checks every key and builds every cell; an error names the field

# %% [markdown]
# ## 2. Run it
#
# `out=` writes a results folder of parquet parts (resumable; `force=True` starts over) and returns its rows,
# one per draw. Without `out=` the rows stay in memory.

# %%
folder = OUT / "sweep"
df = omnijax.run(study, out=folder, force=True, progress=False)
print(len(df), "rows;", df.status_name.value_counts().to_dict())

# %% [markdown]
# ## 3. Group by the labels
#
# `omnijax.labels(df)` lists the columns that tell cells apart (`kappa` included). Group by all of them, never
# by a subset: a subset would pool different cells. Whole-flight metrics (`rms_pos`, `npcf`, ...) are null for
# a draw that did not fly the whole flight, so the failure rate is its own column.

# %%
labels = omnijax.labels(df)
ok = df.status_name == "ok"
table = df.assign(ok=ok).groupby(labels, observed=True).agg(
    draws=("draw", "size"), ok=("ok", "sum"), rms_pos_median=("rms_pos", "median"),
    rms_att_deg_median=("rms_att_deg", "median"), npcf_median=("npcf", "median"))
table["failed"] = 1 - table.ok / table.draws
print(table.reset_index().drop(columns=["controller", "maneuver"]).to_string(index=False))

# %% [markdown]
# ## 4. One plot
#
# The empirical distribution of the RMS position error of the perturbed cells, per airframe and gain, over all
# draws of a cell: a failed draw has no whole-flight error, so each curve ends at its cell's fraction of ok draws.

# %%
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

fig, ax = plt.subplots(figsize=(6, 3.5))
perturbed = df[df.perturbation != "none"]
for (config, kappa), rows in perturbed.groupby(["config", "kappa"], observed=True):
    err = np.sort(rows.rms_pos.dropna().to_numpy())  # the draws that flew the whole flight
    ax.step(err, np.arange(1, len(err) + 1) / len(rows), where="post", label=f"{config}, κ = {kappa:g}")
ax.set(xscale="log", xlabel="RMS position error (m)", ylabel="fraction of draws", ylim=(0, 1))
ax.legend()
fig.tight_layout()
plot = OUT / "rms_pos_ecdf.png"
fig.savefig(plot, dpi=100)
print("plot:", plot)

# %% [markdown]
# ## 5. Replay the worst draw
#
# Every row can be re-flown exactly, in its part's own batch shape, with its time series
# (`omnijax simulate --from DIR --cell C --draw I` on the command line). The worst draw is the one with the
# largest RMS position error among those that flew, or the first failure if there is one.

# %%
from omnijax import simulate  # noqa: E402

failed = df[~ok]
worst = failed.iloc[0] if len(failed) else df.loc[df.rms_pos.idxmax()]
rep = simulate.replay(folder, worst.cell_id, int(worst.draw))
series = simulate.to_frame(rep.result)
print(f"{worst.cell_id} draw {worst.draw}: {worst.status_name}, replay relative difference {rep.max_rel_diff:.1e}")
columns = ["t", "X", "X_ref", "Z", "Z_ref", "theta", "theta_ref"]
print(series[columns].iloc[:: max(1, len(series) // 5)].to_string(index=False))
