"""Rendering: overlays, textured warps, animations and plots."""
