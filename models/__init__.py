"""Parameter sets (TOML) with their sources; read by :mod:`orv_ocp.presets`."""
