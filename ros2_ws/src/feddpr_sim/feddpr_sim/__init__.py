"""feddpr_sim: the ROS-free UAV-MEC simulator core of feddpr (paper section 2).

Modules (import the one you need; this package import stays light on purpose):

- ``feddpr_core.config``      typed configuration (Table 2), ``load_config``
- ``feddpr_sim.physics``     hardware (eqs (1)-(3)) and rotary-wing power (eq. (6))
- ``feddpr_sim.world``       ``FleetWorld``: the J task areas stepped together; ``episode_seed``
- ``feddpr_sim.observation`` the observation layout (docs/simulator.md)
- ``feddpr_sim.gym_env``     Gymnasium env ``feddpr/UavMec-v0`` (imports gymnasium)
"""
