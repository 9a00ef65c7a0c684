"""STO-MPC replanner (with GO-MPC and APF-MPC baselines) and the replanner node."""
