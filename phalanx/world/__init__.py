"""The world: kinematics, LIDAR ray casting, the world model and its server process."""
