"""Missions in pipe networks: route planning, the reference, the mission runner and its metrics (thesis Table 3.2, 3.3)."""
