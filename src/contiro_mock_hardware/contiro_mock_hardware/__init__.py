"""Plant simulation of the rig, serial device emulators on pseudo-terminals, and the mock hardware node."""
