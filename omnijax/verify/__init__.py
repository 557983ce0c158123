"""Independent checks of omnijax's dynamics against a multibody engine (MuJoCo).

``mujoco_model`` builds the airframe from bodies, joints and actuators (no omnijax
equation is used inside MuJoCo); ``compare`` flies the same controller on both plants.
MuJoCo is optional: importing this package does not import it.
"""
