"""What a run leaves behind: energy meter, trace, summary, report and plots."""
