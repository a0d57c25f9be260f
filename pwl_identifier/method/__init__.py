"""The method (ROS-free): the system description, spring types, the Legendre expansion, Step 1 (DPE
least squares) and Step 2 (closed-form extraction), the exact-basis refinement, the baseline,
noise handling and results.
"""
