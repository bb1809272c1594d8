"""What every package of this project shares and that belongs to none of them: the edge
helpers of common.io (atomic writes, output-folder locks, TOML, figures, seeds). It imports
nothing of ours."""
