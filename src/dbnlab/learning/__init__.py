"""dbnlab.learning"""
