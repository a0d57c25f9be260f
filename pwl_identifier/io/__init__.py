"""Wire and storage (ROS-free): CDR messages, rosbag2-compatible MCAP bags, offline identification
of bags and fleets.
"""
