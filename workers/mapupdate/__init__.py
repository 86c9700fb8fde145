"""Map updates (docs/updates.md): a re-survey of part of a map compared with it and built into a new version.

- :mod:`workers.mapupdate.register`: the scan registered to the map (planes, then ICP on the unchanged part);
- :mod:`workers.mapupdate.diff`: the scan's planes matched to the map's: kept, moved, reshaped, removed, new.
"""
