"""The solve layer: the adapter interface every back-end implements (:mod:`.interface`),
the one solve driver that runs every method on every back-end (:mod:`.driver`), the base
class back-ends share (:mod:`.backend`) and the adapter contract tests (:mod:`.contract`)."""
