"""Reports: Tables 4-5, Figures 1-2 and the self-contained HTML report of a study."""
