"""The closed loop on top of planning and the world: DiPPeST driving the simulated Go1 from its
head camera (``planned``)."""
