"""Physical models: valves, FAMs and loads, as CasADi expressions. No grids, no solvers."""
