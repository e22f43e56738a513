"""feddpr_core: what every feddpr package shares, and the one home of the ROS helpers.

Every other package depends on this one (core <- sim <- agents <- server; the bridge uses
all four). Import the module you need; this package import stays light on purpose (the
entry points in ``executables`` rely on it).

ROS-free:

- ``feddpr_core.config``        typed configuration (the paper's Table 2, ``paper.yaml``,
  ``presets/``), ``load_config``
- ``feddpr_core.hashing``       model hashes, upload checksums, configuration hashes
- ``feddpr_core.credentials``   the UAVs' upload keys and signatures
- ``feddpr_core.run_identity``  run ids, and following the server's run
- ``feddpr_core.numerics``      the numeric contract: fingerprints, MKL's reproducible mode
- ``feddpr_core.model_chunks``  the model's chunked wire format (sizes, reassembly)
- ``feddpr_core.uav_ids``       1-based UAV ids, and the two conversions to fleet rows

The ROS layer (rclpy; ``tests/workspace/test_core_boundaries.py`` keeps it to these):

- ``feddpr_core.qos``           every topic's and service's QoS profile
- ``feddpr_core.ros_params``    parameters with descriptors, ``run_node`` and clean shutdown
- ``feddpr_core.lean_wait``     the one use of rclpy's private API, with its measurement
- ``feddpr_core.model_transfer`` a model chunk as a ``ModelParameters`` message
- ``feddpr_core.executables``   every console script, signals held from the first moment
"""
