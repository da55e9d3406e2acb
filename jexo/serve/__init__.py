"""jexo.serve"""
