"""DiPPeST local planner (in progress): Lucas-Kanade waypoint tracking."""
