"""The SAC+HER FetchReach study: config, environments, training, run outputs, scheduling and analysis."""

try:  # gymnasium-robotics prints a notice about its Adroit envs' rewards at import; this study uses FetchReach only
    from farama_notifications import notifications as _notifications

    _notifications.pop("gymnasium_robotics", None)
except ImportError:  # pragma: no cover (a dependency of gymnasium-robotics)
    pass
