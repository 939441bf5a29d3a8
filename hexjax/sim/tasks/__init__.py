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

Status and grasping per task:

=================  ====================  ============================  =======================
task               robots                grasp                         status
=================  ====================  ============================  =======================
mirror_pose (1)    all six               none                          done (+ fast,
                                                                       intervention variants)
pour (2)           compact, wheeled      assisted, one hand (bottle)   done (+ distractors,
                                                                       position variants)
human_assistant    all six               assisted, two hands (box)     planned
walk_stop          all six               none                          planned
kneel_pick         compact               assisted, one hand (blocks)   planned
tidy_table         compact, wheeled      assisted, one hand            planned
bring_pack         compact, wheeled      assisted, one and two hands   planned
box_convey         legged robots         assisted, two hands (box)     planned
=================  ====================  ============================  =======================

Grasping is *assisted* everywhere (``grasp``): contact grasps of a two-finger gripper are not
reliable at the MJX solver settings that keep a batch fast. Locomotion is *kinematic* for legged
robots (a welded mocap anchor carries the base; see ``locomotion``) until the trained whole-body
controllers replace it; the wheeled robot drives its real base servos.
"""
