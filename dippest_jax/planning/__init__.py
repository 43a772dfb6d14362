"""Planning: the global planner DiPPeR (``planner``: pixel problems in, scored paths out), path
validity (``validity``) and the zero-shot local planner DiPPeST (``dippest`` with Lucas-Kanade
tracking ``lk``, waypoint selection ``selection`` and recorded footage ``footage``)."""
