"""The simulated task suite that mirrors HEX's real-robot evaluation (paper, Sec. 4).

    from hexjax.sim.tasks import registry, experts
    registry.names()                          # implemented tasks
    registry.robots("pour")                   # robots that can do a task
    env = registry.make_env("pour", "compact", TaskConfig(variant="distractors",
                                                          camera=CameraConfig()))
    final, records = experts.rollout(env, experts.make(env), key, n_envs=256)

Modules: ``base`` (Task, TaskEnv, TaskConfig), ``scene`` (props, tables, mannequins on the robot's
MjSpec), ``registry``, ``grasp`` (assisted grasp), ``locomotion`` (kinematic legs until the WBC
is trained), ``geometry`` (pose helpers), one module per task, ``experts`` (scripted programs).

Robots, grasping and variants per task (expert success: ``envs/README.md``):

=================  ====================  ===================================  =====================
task               robots                grasp                                variants
=================  ====================  ===================================  =====================
mirror_pose (1)    all six               none                                 fast, intervention
pour (2)           compact, wheeled      assisted, one hand (bottle)          distractors, position
human_assistant    all six               assisted, two hands (box)            distractors, lighting
walk_stop          all six               none                                 person, cart
kneel_pick         compact               assisted, one hand (blocks)          dynamic, unseen
tidy_table         compact, wheeled      assisted, one hand                   shuffled
bring_pack         compact, wheeled      assisted, two hands (box) + one hand -
box_convey         legged robots         assisted, two hands (box)            far
=================  ====================  ===================================  =====================

Grasping is *assisted* everywhere (``grasp``): contact grasps of a two-finger gripper are not
reliable at the MJX solver settings that keep a batch fast. Locomotion is *kinematic* for legged
robots by default (a welded mocap anchor carries the base; see ``locomotion``); with
``make_env(..., controllers="ckpts/<robot>")`` the released whole-body controllers walk, stand and
kneel instead (``lower``), and a task refuses a controller without a skill it uses
(``registry.TASKS[...].skills``). The wheeled robot drives its real base servos.
"""
