//! One-line SVG `<text>` elements. The `svg` crate's own `Text` element puts
//! its content on lines of their own, which renderers may show as spaces
//! around a centred label; this one keeps `<text ...>content</text>`.

use svg::Node;
use svg::node::Value;
use svg::node::element::Element;

/// A `<text>` element holding `content` on its own line.
#[derive(Debug, Clone)]
pub struct TextLine(Element);

impl TextLine {
    /// A text element with this content (escaped when written).
    pub fn new(content: &str) -> Self {
        let mut e = Element::new("text");
        e.append(svg::node::Text::new(content));
        TextLine(e)
    }

    /// Sets an attribute.
    pub fn set(mut self, name: &str, value: impl Into<Value>) -> Self {
        self.0.assign(name, value);
        self
    }

    /// The element, to add to a group or document.
    pub fn into_element(self) -> Element {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn content_stays_on_the_line_and_is_escaped() {
        let e = TextLine::new("a < b & c").set("x", 1.5).into_element();
        assert_eq!(e.to_string(), r#"<text x="1.5">a &lt; b &amp; c</text>"#);
    }
}
