"""dbnlab.inference"""
