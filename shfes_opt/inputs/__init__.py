"""Input files: the one reader of ``{ value, source }`` parameter files (:mod:`.params`), the physical range of
every key (:mod:`.ranges`), the plant description (:mod:`.model`) and the shipped data files and the names of
files inside files (:mod:`.data`)."""
