//! Enums chosen by name (a backend, a task, a mode, a controller, ...): one way to parse and
//! print them. [`Named`] lists an enum's values and their names; [`named!`](crate::named!)
//! writes its `FromStr` and `Display` from that list, so the names in the CLI, the JSON
//! output and the error messages are the same strings everywhere. Std only: [`UnknownName`]
//! becomes [`crate::Error::Input`] through `From`.

/// An enum whose values each have one lower-case name; [`named!`](crate::named!) writes its
/// `FromStr` and `Display`.
pub trait Named:
    Copy + PartialEq + std::str::FromStr<Err = UnknownName> + std::fmt::Display + 'static
{
    /// What a value of it is called in messages (`backend`, `mode`, ...).
    const WHAT: &'static str;
    /// Every value, in the order help texts list them.
    const ALL: &'static [Self];
    /// The value's name (`cpu`, `fkd`, `mppi-kinematic`, ...).
    fn name(self) -> &'static str;

    /// Every name, in [`Named::ALL`]'s order.
    fn names() -> Vec<&'static str> {
        Self::ALL.iter().map(|v| v.name()).collect()
    }

    /// The value called `s`, or an error listing the names.
    fn from_name(s: &str) -> Result<Self, UnknownName> {
        Self::ALL
            .iter()
            .copied()
            .find(|v| v.name() == s)
            .ok_or_else(|| UnknownName {
                what: Self::WHAT,
                given: s.to_string(),
                names: Self::names(),
            })
    }
}

/// A name that is none of an enum's values.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownName {
    /// What was being named (`backend`, ...).
    pub what: &'static str,
    /// The name given.
    pub given: String,
    /// The names there are.
    pub names: Vec<&'static str>,
}

impl std::fmt::Display for UnknownName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "`{}` is not one of {}",
            self.given,
            self.names.join(", ")
        )
    }
}

impl std::error::Error for UnknownName {}

/// Implements `FromStr` (through [`Named::from_name`]) and `Display` (the name) for a
/// [`Named`] enum.
#[macro_export]
#[doc(hidden)]
macro_rules! named {
    ($t:ty) => {
        impl std::str::FromStr for $t {
            type Err = $crate::named::UnknownName;
            fn from_str(s: &str) -> std::result::Result<$t, Self::Err> {
                <$t as $crate::named::Named>::from_name(s)
            }
        }

        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str($crate::named::Named::name(*self))
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Colour {
        Red,
        DarkBlue,
    }

    impl Named for Colour {
        const WHAT: &'static str = "colour";
        const ALL: &'static [Colour] = &[Colour::Red, Colour::DarkBlue];
        fn name(self) -> &'static str {
            match self {
                Colour::Red => "red",
                Colour::DarkBlue => "dark-blue",
            }
        }
    }

    crate::named!(Colour);

    #[test]
    fn names_round_trip_and_unknown_ones_list_the_choices() {
        for &c in Colour::ALL {
            assert_eq!(c.to_string().parse::<Colour>(), Ok(c));
        }
        let e = "blue".parse::<Colour>().unwrap_err();
        assert_eq!(e.to_string(), "`blue` is not one of red, dark-blue");
        let e: crate::Error = e.into();
        assert_eq!(
            e.to_string(),
            "input `colour`: `blue` is not one of red, dark-blue"
        );
    }
}
