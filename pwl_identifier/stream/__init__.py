"""Streaming (ROS-free): samples from message batches aligned on one time base, windows and their
fits, flow control.
"""
