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
# # One training run: SAC + HER on FetchReach-v4
#
# Trains one (variant, seed) run of a study design, unless it is already up to date (a finished run is never
# recomputed), then plots its evaluation curve and training diagnostics. The scheduler (`make study`) executes
# this notebook once per run with papermill; the executed copy is kept in the run folder as `train.ipynb`.

# %% tags=["parameters"]
variant = "core"  # a file name in ablations/
seed = 42  # run seed
design = "smoke"  # study design: "full" or "smoke" (config overrides and results root)
results_root = None  # write under another results root (None: the design's)
episodes = None  # override the number of training episodes (None: the design's)

# %%
from study import numerics

numerics.pin()  # first, before numpy/torch/mujoco load: the CPU kernels of pinned runs (study.numerics)

import warnings

import matplotlib.pyplot as plt

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm.auto without ipywidgets

from study import design as design_mod
from study import schedule
from study.analysis import figures, load

study_design = schedule.resolve_design(design, results_root)
cfg = schedule.run_config(study_design, variant, seed, episodes)
folder, trained = schedule.train_one(study_design, variant, seed, episodes)
print(
    f"{variant} seed {seed} ({design}): {'trained' if trained else 'up to date, not retrained'} -> "
    f"{design_mod.rel_path(folder.path)}"
)
print(f"config hash {cfg.config_hash()}: {cfg.episodes} episodes of {cfg.max_episode_steps} steps, "
      f"{cfg.updates_per_episode} updates per episode, her={cfg.her}, buffer {cfg.buffer_size}")

# %% [markdown]
# ## Evaluation curve
# Deterministic policy on the run's fixed test goals: success at the final step, and the final distance.

# %%
evals = load.read_evals(folder)
figures.plot_eval_curve(evals, title=f"{variant}, seed {seed}")
plt.show()
evals.tail()

# %% [markdown]
# ## Training diagnostics
# Means over each episode's gradient updates (alpha: its value after the episode's last update).

# %%
train = load.read_train(folder)
figures.plot_diagnostics(train)
plt.show()
meta = folder.read_meta()
print(f"wall time {meta['wall_s']:.1f} s on {meta['device']}, timings {meta['timings']}")
