"""The robot side: a simulated Sawyer (PyBullet) behind an Intera-style API, preset cut / stab /
flip / push trajectories, and the executor service (`teleop robot`). See docs/robot.md.

    >>> from services.robot_side.intera import Limb, SawyerSim
    >>> sim = SawyerSim(); limb = Limb(sim)
"""
