"""MJX Go1 world (placeholder: see the MJX issue)."""
