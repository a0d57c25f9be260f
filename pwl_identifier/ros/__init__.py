"""ROS 2 adapters: the identifier node, the bag recorder and player nodes, /diagnostics reports,
the shared node runner.
"""
