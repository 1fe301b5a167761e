"""The SAC+HER FetchReach study: config, environments, training, run outputs, scheduling and analysis."""
