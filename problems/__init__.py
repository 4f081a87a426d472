"""Problem files shipped with orv-ocp (TOML); found with :func:`orv_ocp.problem.shipped`."""
