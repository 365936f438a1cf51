from services.robot_side.sdk.examples import joint_springs_defaults

defaults = joint_springs_defaults()
