"""Host-side hardware I/O that is not a Drake system: the wall clock, the endoscope grabber thread, the
console's keys (lapdrake.stations.hardware_station wraps them in systems)."""
