"""avg: audio-visual grounding of referring expressions for robotic manipulation."""

__version__ = "0.1.0"
