"""jexo.sim"""
