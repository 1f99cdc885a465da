"""omnizen.stack.motion: wheel kinematics node and the path follower."""
