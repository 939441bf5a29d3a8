"""Browser viewer (viser): replay MCAP episodes, drive a live MJX batch, draw policy overlays.

Entry point: ``python -m hexjax.view replay PATH`` or ``python -m hexjax.view live --robot NAME``
(``hexjax.view``). Layers, each importing only those before it:

    convert   pure MjModel -> meshes/transforms and part state -> qpos conversions (tested
              against MuJoCo's own geom poses)
    app       the server (127.0.0.1 unless ``--host``) and ``RobotScene``, one robot in the scene
    overlays  targets, ghost robot, action-chunk hand paths, MoE routing heatmap, from arrays
    replay    episodes -> qpos -> body poses; timeline, play/pause, speed, camera image, labels
    live      a jitted env batch with a pluggable policy, command GUI and arm gizmos
"""
