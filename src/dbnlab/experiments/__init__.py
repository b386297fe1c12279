"""dbnlab.experiments"""
