"""Bob: the .rbs converter, the committed MJCF, joint tables and mass scaling."""
