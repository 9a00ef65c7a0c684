"""Super-twisting observer (with Kalman and finite-difference baselines) and the observer node."""
