"""jexo.data"""
