"""jexo.propagate"""
