"""sarl: search-and-rescue lifelong reinforcement learning on a simulated TurtleBot 2."""

__version__ = "0.1.0"
