"""postproc: from coarse waypoints to an executable UR5 trajectory.

Not built yet: the clearance NLP (CasADi), the time law (TOPPRA, Ruckig) and the exports are the
subject of the issue "From waypoints to a certified UR5 trajectory". Nothing here yet.
"""
