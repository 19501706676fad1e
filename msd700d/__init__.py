"""msd700d: GPS + wheel-odometry EKF position daemon for the MSD700 skid-steer robot."""

__version__ = "0.1.0"
