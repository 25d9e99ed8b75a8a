"""Server core of fednpg-ros: vectors in, vectors out (no torch, no ROS at import)."""
