"""Results: the transactional store (:mod:`.store`) and rows -> matrix (:mod:`.matrix`)."""
