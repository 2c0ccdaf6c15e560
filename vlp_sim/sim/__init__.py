"""Simulation: camera model, LED drives, sensor, scenes, Mitsuba rendering and labelled frames."""
