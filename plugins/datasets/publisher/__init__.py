"""The six real datasets read as their publishers ship them (``format: publisher``), or from the
UnCLe file lists (``format: uncle``; ``auto``, the default, picks the lists when the root holds
them). See each module's docstring for the layout it expects and the choices it makes."""

from .base import DatasetError, PublisherAdapter, PublisherOptions
from .kitti import KITTI
from .nyu_v2 import NYUv2
from .scannet import ScanNet
from .vkitti import VirtualKITTI
from .void import VOID
from .waymo import Waymo

PUBLISHER_DATASETS = [NYUv2, ScanNet, VOID, KITTI, VirtualKITTI, Waymo]

__all__ = ["PUBLISHER_DATASETS", "PublisherAdapter", "PublisherOptions", "DatasetError", "KITTI",
           "NYUv2", "ScanNet", "VirtualKITTI", "VOID", "Waymo"]
