"""kitti_io package."""
