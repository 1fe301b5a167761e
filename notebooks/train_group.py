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
# # Several training runs in one process: SAC + HER on FetchReach-v4
#
# Trains the given runs of a study design together, their SAC updates in lockstep (`study.group`): each run
# writes the same files, byte for byte, as trained alone, in much less time per run. Runs already up to date
# are not retrained. The scheduler (`make study`) executes this notebook once per group with papermill; each
# run's own notebook (`train.ipynb` in its folder) is executed afterwards and plots that run.

# %% tags=["parameters"]
runs = ["core/seed-3", "no_her/seed-3"]  # "<variant>/seed-<seed>" of the design
design = "smoke"  # study design: "full" or "smoke" (config overrides and results root)
results_root = None  # write under another results root (None: the design's)

# %%
from study import numerics

numerics.pin()  # first, before numpy/torch/mujoco load: the CPU kernels of pinned runs (study.numerics)

import warnings

import matplotlib.pyplot as plt

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm.auto without ipywidgets

from study import design as design_mod
from study import schedule
from study.analysis import load

study_design = schedule.resolve_design(design, results_root)
pairs = [schedule.parse_run_key(key) for key in runs]
outcome = schedule.train_group_runs(study_design, pairs)
for key, (folder, trained) in zip(runs, outcome, strict=True):
    print(f"{key} ({design}): {'trained' if trained else 'up to date, not retrained'} -> {design_mod.rel_path(folder.path)}")

# %% [markdown]
# ## Evaluation curves
# Deterministic policy on each run's fixed test goals: success at the final step.

# %%
fig, ax = plt.subplots(figsize=(7, 4))
for key, (folder, _) in zip(runs, outcome, strict=True):
    evals = load.read_evals(folder)
    ax.plot(evals["episode"], evals["success_rate"], label=key)
ax.set(xlabel="training episode", ylabel="test success rate", ylim=(-0.02, 1.02))
ax.legend(fontsize="small")
plt.show()
