"""The vessel and its sea: eq. 1 and its RK4 integrator, Fossen's 3-DOF hull in a current and
wind, the bundled vessel types, seeded parameter errors, and a plant as a vessel steps it."""
