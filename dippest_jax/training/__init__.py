"""Training DiPPeR: random solvable maps and exact shortest paths (``data``), the training loop
(``train``) and held-out evaluation (``evaluate``)."""
