# viewer_node: the live view in Foxglove (contiro up GRAPH --view; docs/architecture.md).
#   viewer_node --ros-args --params-file config/rig.yaml --params-file config/viewer.yaml
viewer:
  ros__parameters:
    host: 127.0.0.1              # this machine only; 0.0.0.0 to open it from another computer
    port: 8765                   # Foxglove: Open connection -> ws://127.0.0.1:8765
    rate_hz: 20.0                # scene and signals per second
    uncertainty_sigmas: 3.0      # obstacle ellipsoids at 3 sigma of the position estimate
    obstacles:                   # as config/observer.yaml
      ids: [static_0, slider_0]
      radii_m: [0.025, 0.025]
