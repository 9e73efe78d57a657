"""Annotated images of measured apples (thesis colours), shared by `applefit run` and the ROS node."""

from applefit.viz.annotate import ARROW_RGB, annotate, save_image

__all__ = ["ARROW_RGB", "annotate", "save_image"]
