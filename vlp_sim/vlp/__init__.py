"""Visible light positioning from images: LED detection, features, LED-ID, pose solving, locate."""
