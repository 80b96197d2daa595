"""Map worlds from real HD and SD maps, and MapTR-style ground truth in the ego frame."""
