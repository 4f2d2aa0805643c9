"""multion.agents"""
