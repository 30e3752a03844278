"""feel"""
