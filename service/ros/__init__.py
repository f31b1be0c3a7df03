"""ROS recordings without ROS: bags (ROS 1, ROS 2 sqlite3/MCAP) as registered RGB-D frames.

:class:`BagReader` (``bag.py``) finds the topics, intrinsics and depth -> color transform and
yields :class:`segmentation.frame.Frame` objects; ``images.py`` decodes image and camera-info
messages; ``sync.py`` pairs color and depth by approximate time; ``extrinsics.py`` finds the
recorded transform.
"""

from service.ros.bag import BAG_SUFFIXES, Align, BagOptions, BagReader, BagStreams, is_bag

__all__ = ["BAG_SUFFIXES", "Align", "BagOptions", "BagReader", "BagStreams", "is_bag"]
