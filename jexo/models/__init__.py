"""jexo.models"""
