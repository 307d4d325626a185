"""The plant and the closed loop: the whole electromechanical plant as one CasADi function (:mod:`.plant`), the
plant alone (:mod:`.openloop`), the loop closed with a controller (:mod:`.closedloop`), its rotation symmetry
(:mod:`.symmetry`) and the stability verdict with the unfitted eddy response (:mod:`.exact_eddy`)."""
