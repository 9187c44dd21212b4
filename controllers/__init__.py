"""Closed-loop controllers behind one interface (shipped as ``nomj.controllers``)."""
