"""The task methods: swing (the paper's) and the PTP baseline, each a transition table and one
spec per state."""
