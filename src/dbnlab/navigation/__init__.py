"""dbnlab.navigation"""
