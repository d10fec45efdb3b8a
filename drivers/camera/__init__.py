"""Cameras: the :class:`Camera` protocol, the GenICam driver on harvesters, and the
pixel-format codec. ``sim.devices.camera.SimCamera`` implements the same protocol."""

from .base import Camera, CameraInfo
from .codec import PIXEL_FORMATS, decode_frame, encode_frame
from .device import GenICamCamera, default_cti_files

__all__ = [
    "PIXEL_FORMATS",
    "Camera",
    "CameraInfo",
    "GenICamCamera",
    "decode_frame",
    "default_cti_files",
    "encode_frame",
]
