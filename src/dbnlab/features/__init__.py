"""dbnlab.features"""
