"""Command-line tools: pwl_identify, pwl_fleet, pwl_bag, pwl_demo.
"""
