"""The ground station side: launching and supervising the processes of a run."""
