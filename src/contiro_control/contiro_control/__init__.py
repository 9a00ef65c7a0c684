"""ADO-RITSMC controller (with FNTSMC baseline), tension allocation and the controller node."""
