"""Reports of sweep folders: tables, the paper's claims checked with numbers, figures."""
