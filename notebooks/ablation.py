# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python (sac-her)
#     language: python
#     name: sac-her
# ---

# %% [markdown]
# # One ablation next to `core`
#
# One variant across the design's seeds, side by side with the base variant `core`: per-seed success curves,
# the IQM success curve with 95% stratified-bootstrap intervals (rliable), and the final performance.
# Finished runs are reused; missing or stale ones are trained first through the package's scheduler.
# With few seeds the intervals are wide: read them as what the data cannot rule out.

# %% tags=["parameters"]
variant = "per"  # the ablation: a file name in ablations/
design = "smoke"  # study design: "full" or "smoke"
results_root = None  # another results root (None: the design's)
jobs = None  # parallel training jobs for missing runs (None: the number of cores)

# %%
from study import numerics

numerics.pin()  # first, before numpy/torch/mujoco load: the CPU kernels of pinned runs (study.numerics)

import warnings

import matplotlib.pyplot as plt

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm.auto without ipywidgets

from study import schedule
from study.analysis import figures, load, stats
from study.design import BASE_VARIANT

study_design = schedule.resolve_design(design, results_root)
variants = [BASE_VARIANT, variant]
states = schedule.ensure_runs(study_design, variants, jobs)
print(schedule.describe_plan(states))
evals = load.load_evals(study_design, variants)

# %% [markdown]
# ## Success curves per seed

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True, constrained_layout=True)
for ax, name in zip(axes, variants):
    figures.plot_seed_curves(evals, name, ax=ax)
plt.show()

# %% [markdown]
# ## IQM success with 95% intervals

# %%
scores = {}
for name in variants:
    scores[name], episodes_axis = stats.score_matrix(evals, name)
points, intervals = stats.iqm_curve_intervals(scores, reps=study_design.bootstrap_reps)
colors = figures.variant_colors(study_design.variants)
figures.plot_interval_curves(episodes_axis, points, intervals, colors=colors)
plt.show()

# %% [markdown]
# ## Final performance
# Success at the last evaluation: IQM and mean over seeds with 95% intervals.

# %%
final_points, final_intervals = stats.final_iqm_and_mean(scores, reps=study_design.bootstrap_reps)
figures.plot_final_comparison(final_points, final_intervals)
plt.show()
final = evals[evals["episode"] == evals["episode"].max()]
final.pivot(index="seed", columns="variant", values="success_rate")
