"""Posed RGB-D folders (ScanNet-export layout and the poses.txt variant) -> benchmark packs."""
