"""jexo.train"""
