"""Synchronisation by header stamps: joints interpolated at each image stamp, stamp-quality figures."""
