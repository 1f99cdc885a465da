"""omnizen.stack.core: shared algorithm foundations (geometry, robot, kinematics, grid maps); no Zenoh."""
