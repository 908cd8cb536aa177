"""A flow-matching trajectory planner (temporal U-Net, Diffuser-style) for Maze2D."""
