"""cablecell: the cell controller (scan-cycle runtime and PLC program)."""
