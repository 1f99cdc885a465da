"""omnizen.sim: the MuJoCo simulator of the SBU omni robot.

- `omnizen.sim.world`: world files (`load_world`, `World.occupancy`, ...); `maze`: generator.
- `omnizen.sim.simulator.Simulator`: the in-process API (wheel speeds in, readings out).
- `omnizen.sim.sim_node.SimNode`: the Zenoh node (clock, sensors, truth, contacts).
- `omnizen.sim.plot` / `omnizen.sim.render`: matplotlib plots / offscreen MuJoCo pictures.

Nothing is imported here on purpose: `render` must set MUJOCO_GL before mujoco is imported.
See docs/simulator.md and docs/worlds.md.
"""
