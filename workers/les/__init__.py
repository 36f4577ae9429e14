"""The ``les`` queue: LES launches and the periodic harvest of their run folders."""
