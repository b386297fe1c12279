"""dbnlab.decision"""
